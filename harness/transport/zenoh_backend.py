"""The Zenoh backend of ``Transport``: the only module of the project that imports zenoh.

Session set-up (``ZenohArgs`` → ``zenoh_config`` → ``ZenohTransport``), zenoh-python-examples style:

1. base config: ``--zenoh-config FILE.json5`` if given, else Zenoh's defaults (peer mode);
2. ``scouting/multicast/enabled = false`` always (runs never leak into each other; re-enable with
   ``--cfg scouting/multicast/enabled:true``); ``mode``: the flag/scenario's, else ``peer``
   (with a config file and no flag, the file's);
3. ``--connect`` / ``--listen`` endpoints; when no listen endpoint is given and no config file,
   a node listens on ``tcp/127.0.0.1:0`` if every connect endpoint is loopback (so peers reach
   each other directly over loopback, never on other interfaces), else on Zenoh's default;
4. each item of the scenario's ``transport.zenoh_cfg``, then each ``--cfg KEY:VALUE`` (VALUE is
   JSON5), inserted last, so they win (the orchestrator's router takes ``transport.zenoh_cfg`` too).

Transport security (``harness.transport.security``): the orchestrator writes each node's session
config (user/password or TLS certificate, access control, listen endpoints) and passes it as
``--zenoh-config``; ``security_of`` reads back what a config secures (shown by ``describe``, never a
secret), ``identity_of`` whose credentials it holds (a node refuses another identity's); a secure
session that cannot connect says the credentials may have been refused.

Any bad value raises ``TransportConfigError`` (a ``TransportError`` *and* a ``ConfigError``)
naming the flag and the value; Zenoh's own messages are shortened (no Rust source paths).

Topology (measured, see tests/process/): the orchestrator's session is a router listening on a
free loopback port; every node connects to it and listens on its own loopback port. Zenoh gossip
then makes plant and controller connect to each other directly, so control traffic takes one hop
and never passes through the orchestrator's process. A star through a *peer* does not work:
Zenoh 1.x peers do not forward between other peers (a router does, at the cost of a second hop).

QoS (``harness.wire.topics.Qos``): CONTROL = DROP, REAL_TIME, express; LIFECYCLE = DROP,
INTERACTIVE_HIGH, express (in Zenoh 1.x a blocked put can wait seconds, so nothing inside a loop
blocks); RELIABLE = BLOCK, INTERACTIVE_HIGH, express (shutdown messages, orchestrator events).
Callbacks only hand the sample on (bytes and receive time); they never call Zenoh.
"""

from __future__ import annotations

import base64
import json
import re
import socket
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Callable, TypeVar

import zenoh

from controller.errors import ConfigError, TransportError
from harness.transport.base import Sample, SampleCallback, TokenCallback
from harness.transport.security import endpoint_port, parse_endpoint
from harness.wire.topics import Qos

T = TypeVar("T")


class TransportConfigError(ConfigError, TransportError):
    """A Zenoh setting (flag, file or --cfg item) is invalid. Names the setting and the value."""


# ----------------------------------------------------------------------------- args / config
@dataclass(frozen=True)
class ZenohArgs:
    """Shared Zenoh flags of every node and of the orchestrator.

    connect/listen: endpoints like ``tcp/127.0.0.1:7447``; config_file: a Zenoh JSON5 config;
    cfg: ``KEY:VALUE`` items (KEY a config path such as ``transport/unicast/max_links``, VALUE
    JSON5); mode: ``peer``/``client``/``router`` or None (file's or Zenoh's default).
    """

    connect: list[str] = field(default_factory=list)
    listen: list[str] = field(default_factory=list)
    config_file: str | None = None
    cfg: list[str] = field(default_factory=list)
    mode: str | None = None

    def with_transport(self, transport: Any) -> "ZenohArgs":
        """Merge a scenario ``TransportSection``: its endpoints are appended to the flags'; its mode
        applies unless a mode flag or a config file decides it; its ``zenoh_cfg`` items come before
        the ``--cfg`` flags (so a flag wins)."""
        mode = self.mode
        if mode is None and self.config_file is None:
            mode = getattr(transport, "mode", None)
        return replace(
            self,
            connect=[*self.connect, *getattr(transport, "connect", [])],
            listen=[*self.listen, *getattr(transport, "listen", [])],
            cfg=[*getattr(transport, "zenoh_cfg", []), *self.cfg],
            mode=mode,
        )


ENDPOINT_RULE = "must be an endpoint like tcp/127.0.0.1:7447"
"""What ``is_endpoint`` asks of an endpoint (Zenoh judges the rest)."""


def is_endpoint(endpoint: object) -> bool:
    """``<proto>/<address>``: a string with something after its first '/'."""
    return isinstance(endpoint, str) and bool(endpoint.partition("/")[2])


def _is_loopback_endpoint(endpoint: str) -> bool:
    """True for ``<proto>/<loopback address>:<port>`` (127.x, ::1, localhost); False for anything else,
    an endpoint this parser does not read included (Zenoh judges those)."""
    try:
        return parse_endpoint("--connect", endpoint).loopback
    except ConfigError:
        return False


def _insert(conf: zenoh.Config, path: str, value_json5: str, what: str, shown: object) -> None:
    try:
        conf.insert_json5(path, value_json5)
    except zenoh.ZError as exc:
        raise TransportConfigError(what, shown, f"rejected by Zenoh at config path {path!r}: {_short(exc)}") from None


_RUST_MSG = re.compile(r'msg: "((?:[^"\\]|\\.)*)"')
_PARSE_AT = re.compile(r"-->\s*(\d+):(\d+)")


def _short(exc: BaseException) -> str:
    """Zenoh's reason, readable: the message inside a Rust debug dump (``Json5Err(Message { msg: … })``)
    unescaped; a JSON5 parse error as where it failed and what was expected; the source location cut."""
    raw = str(exc)
    found = _RUST_MSG.search(raw)
    text = raw if found is None else found.group(1).replace("\\n", "\n").replace('\\"', '"').replace("\\\\", "\\")
    if text.lstrip().startswith("-->"):  # the JSON5 parser's own report: position, the text, what it expected
        at = _PARSE_AT.search(text)
        where = f"at line {at.group(1)}, column {at.group(2)}: " if at else ""
        expected = text.rsplit("= ", 1)[1].split(" at /", 1)[0].strip() if "= " in text else "a JSON5 value"
        return f"not JSON5 ({where}{expected}; a string is written in quotes: '\"text\"')"
    text = text.replace("\n", " ")
    cut = text.find(" at /")
    return (text[:cut] if cut > 0 else text)[:300]


def parse_cfg_item(item: str, what: str = "--cfg") -> tuple[str, str]:
    """Split ``KEY:VALUE`` at the first colon; raise TransportConfigError (naming ``what``) if malformed."""
    k, sep, v = item.partition(":")
    if not sep or not k.strip() or not v.strip():
        raise TransportConfigError(what, item, "must be KEY:VALUE with a Zenoh config path and a JSON5 value")
    return k.strip(), v.strip()


def check_cfg_items(items: list[str], what: str = "transport.zenoh_cfg") -> None:
    """Each ``KEY:VALUE`` item as Zenoh takes it (path and value); TransportConfigError naming ``what``
    and the first item it refuses."""
    _insert_items(zenoh.Config(), items, what)


def _insert_items(conf: zenoh.Config, items: list[str], what: str) -> None:
    """Each ``KEY:VALUE`` item inserted into ``conf``; TransportConfigError naming ``what`` and the item."""
    for item in items:
        _insert(conf, *parse_cfg_item(item, what), what, item)


def zenoh_config(args: ZenohArgs) -> zenoh.Config:
    """The Zenoh config of ``args`` (see the module docstring for the order of application)."""
    if args.config_file is not None:
        path = Path(args.config_file)
        if not path.is_file():
            raise TransportConfigError("--zenoh-config", str(path), "must be a readable JSON5 file")
        try:
            conf = zenoh.Config.from_file(str(path))
        except zenoh.ZError as exc:
            raise TransportConfigError("--zenoh-config", str(path), f"must be a valid Zenoh JSON5 config: {_short(exc)}") from None
    else:
        conf = zenoh.Config()
    mode = args.mode if args.mode is not None or args.config_file is not None else "peer"
    if mode is not None:
        if mode not in ("peer", "client", "router"):
            raise TransportConfigError("--zenoh-mode", mode, "must be one of peer, client, router")
        _insert(conf, "mode", json.dumps(mode), "--zenoh-mode", mode)
    _insert(conf, "scouting/multicast/enabled", "false", "scouting/multicast/enabled", False)
    for flag, endpoints in (("--connect", args.connect), ("--listen", args.listen)):
        for ep in endpoints:
            if not is_endpoint(ep):
                raise TransportConfigError(flag, ep, ENDPOINT_RULE)
            if flag == "--connect" and endpoint_port(ep) == 0:
                raise TransportConfigError(flag, ep, "must name the port to connect to (port 0 is no address)")
            _insert(conf, f"{flag[2:]}/endpoints", json.dumps([ep]), flag, ep)  # validate one by one
    if args.connect:
        _insert(conf, "connect/endpoints", json.dumps(list(args.connect)), "--connect", args.connect)
    listen = list(args.listen)
    if not listen and args.config_file is None and all(_is_loopback_endpoint(e) for e in args.connect):
        listen = ["tcp/127.0.0.1:0"]
    if listen:
        _insert(conf, "listen/endpoints", json.dumps(listen), "--listen", listen)
    _insert_items(conf, list(args.cfg), "--cfg/transport.zenoh_cfg")  # transport.zenoh_cfg's items, then --cfg's
    return conf


def free_tcp_endpoint(host: str = "127.0.0.1") -> str:
    """``tcp/<host>:<port>`` with a port that was free a moment ago (bound and released)."""
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    with socket.socket(family, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        port = s.getsockname()[1]
    shown = f"[{host}]" if family == socket.AF_INET6 else host
    return f"tcp/{shown}:{port}"


PORT_ATTEMPTS = 8


def on_free_port(open_fn: Callable[[str], T], host: str = "127.0.0.1", attempts: int = PORT_ATTEMPTS) -> tuple[T, str]:
    """(what ``open_fn(endpoint)`` returned, endpoint) for ``tcp/<host>:<free port>``.

    zenoh-python 1.x cannot report the port it bound for ``tcp/<host>:0``, so the port comes from
    ``free_tcp_endpoint`` (bind, read, release). Another process may take it in between: the open
    then fails with "Address already in use" and is retried on a fresh port, up to ``attempts``
    times; any other error propagates at once. The one retry loop of the project."""
    last: Exception | None = None
    for _ in range(attempts):
        endpoint = free_tcp_endpoint(host)
        try:
            return open_fn(endpoint), endpoint
        except (TransportError, ConfigError) as exc:
            if "in use" not in str(exc).lower():
                raise
            last = exc
    assert last is not None
    raise last


_QOS: dict[Qos, dict[str, Any]] = {
    Qos.CONTROL: dict(congestion_control=zenoh.CongestionControl.DROP, priority=zenoh.Priority.REAL_TIME, express=True),
    Qos.LIFECYCLE: dict(congestion_control=zenoh.CongestionControl.DROP, priority=zenoh.Priority.INTERACTIVE_HIGH,
                        express=True),
    Qos.RELIABLE: dict(congestion_control=zenoh.CongestionControl.BLOCK, priority=zenoh.Priority.INTERACTIVE_HIGH,
                       express=True),
}


class _Publisher:
    def __init__(self, session: zenoh.Session, key: str, qos: Qos) -> None:
        self.key = key
        self.qos = qos
        self._pub = session.declare_publisher(key, **_QOS[qos])

    def put(self, payload: bytes) -> None:
        try:
            self._pub.put(payload)
        except zenoh.ZError as exc:
            raise TransportError(f"put on {self.key} failed: {_short(exc)}") from None


class _Probe:
    """A publisher that never puts, declared for remote destinations only: its matching status
    counts the subscribers of other sessions (Zenoh's matching counts the session's own too)."""

    def __init__(self, session: zenoh.Session, key: str) -> None:
        self.key = key
        self._pub: zenoh.Publisher | None = session.declare_publisher(key, allowed_destination=zenoh.Locality.REMOTE)

    def heard(self) -> bool:
        if self._pub is None:
            return False
        try:
            return bool(self._pub.matching_status.matching)
        except zenoh.ZError:
            return False

    def close(self) -> None:
        pub, self._pub = self._pub, None
        if pub is not None:
            try:
                pub.undeclare()
            except zenoh.ZError:  # the session closed first: undeclared with it
                pass


class _Handle:
    def __init__(self, undeclare: Callable[[], None]) -> None:
        self._undeclare = undeclare
        self._open = True

    def close(self) -> None:
        if self._open:
            self._open = False
            try:
                self._undeclare()
            except zenoh.ZError:
                pass


def config_value(conf: zenoh.Config, path: str) -> Any:
    """The value at ``path`` of a session config (JSON-decoded), None where it has none."""
    try:
        return json.loads(conf.get_json(path))
    except (zenoh.ZError, ValueError):
        return None


def security_of(conf: zenoh.Config) -> str:
    """What a session config secures: "tls" (TLS links only), "acl" (user/password), "acl-only" (access
    control without authentication), or "off". Reads the config; never returns a secret."""
    if config_value(conf, "transport/link/protocols") == ["tls"]:
        return "tls"
    if config_value(conf, "transport/auth/usrpwd/user"):
        return "acl"
    return "acl-only" if config_value(conf, "access_control/enabled") else "off"


TLS_CERTIFICATES = (("certificate", "connect_certificate"), ("certificate", "listen_certificate"),
                    ("CA certificate", "root_ca_certificate"))
"""What a session config's TLS certificates are called, and the config keys under transport/link/tls of each
(``<key>_base64``: the PEM in base64; ``<key>``: a PEM file)."""


def check_certificates(conf: zenoh.Config, config_file: str | None) -> None:
    """A ConfigError naming ``config_file`` if one of the session config's TLS certificates (its own, the
    CA's) is not valid now (``harness.transport.certs.validity_problem``): Zenoh would only fail the
    handshakes, as a connect timeout on the nodes' side. Not checked without the ``cryptography`` package."""
    from harness.transport.certs import cryptography_available, validity_problem

    if not cryptography_available():
        return

    for what, name in TLS_CERTIFICATES:
        pem = _tls_pem(conf, name)
        problem = None if pem is None else validity_problem(pem)
        if problem is not None:
            raise ConfigError("--zenoh-config", config_file,
                              f"its TLS {what} {problem}: make a new bundle (tarc-hil security --force) and copy it "
                              "to every host")


def _tls_pem(conf: zenoh.Config, name: str) -> bytes | None:
    """The PEM of TLS setting ``name`` (``connect_certificate``, …) from its ``_base64`` form or its file;
    None when it is not set or cannot be read (Zenoh judges those)."""
    encoded = config_value(conf, f"transport/link/tls/{name}_base64")
    path = config_value(conf, f"transport/link/tls/{name}")
    try:
        if isinstance(encoded, str) and encoded:
            return base64.b64decode(encoded, validate=True)
        if isinstance(path, str) and path:
            return Path(path).read_bytes()
    except (ValueError, OSError):
        pass
    return None


def identity_of(conf: zenoh.Config) -> str | None:
    """Whose credentials a session config holds: its user/password user (acl) or the common name of its
    TLS certificate (tls: ``connect_certificate_base64`` or ``connect_certificate``, a PEM file); None
    without credentials, or for a certificate when the ``cryptography`` package is not installed. Never
    returns a secret."""
    user = config_value(conf, "transport/auth/usrpwd/user")
    if isinstance(user, str) and user:
        return user
    from harness.transport.certs import common_name_of, cryptography_available

    pem = _tls_pem(conf, "connect_certificate")
    if pem is None or not cryptography_available():
        return None

    return common_name_of(pem)


def check_identity(conf: zenoh.Config, node_name: str, config_file: str | None) -> None:
    """A ConfigError if the session config holds another identity's credentials (its user/password user
    or certificate CN is not ``node_name``): with them the access control takes the node for that
    identity and drops what it publishes (its liveliness token too: it would wait for a start that never
    comes) — e.g. ``tarc-hil node plant --zenoh-config DIR/controller.json5``."""
    try:
        who = identity_of(conf)
    except ConfigError as exc:
        raise ConfigError("--zenoh-config", config_file, f"its TLS certificate {exc.rule}") from None
    if who is not None and who != node_name:
        raise ConfigError("--zenoh-config", config_file,
                          f"must hold {node_name}'s credentials (node {node_name}): it holds {who}'s; give "
                          f"{node_name}'s config (a bundle's {node_name}.json5)")


class ZenohTransport:
    """A Zenoh session as a ``Transport`` (context manager; ``close()`` is idempotent)."""

    in_process = False

    def __init__(self, args: ZenohArgs) -> None:
        self.args = args
        conf = zenoh_config(args)
        self.security = security_of(conf)
        if self.security == "tls":
            check_certificates(conf, args.config_file)  # an expired bundle: said here, not as handshake timeouts
        listen = config_value(conf, "listen/endpoints")
        self._listen = ",".join(listen) if isinstance(listen, list) and listen else (
            "none" if listen == [] else "auto")
        try:
            self.session = zenoh.open(conf)
        except zenoh.ZError as exc:
            where = f"connect={list(args.connect)}, listen={list(args.listen)}"
            hint = ""
            if self.security in ("acl", "tls") and args.connect and "in use" not in str(exc).lower():
                hint = (f" (transport security {self.security}: the router may have refused this session's "
                        f"{'user/password' if self.security == 'acl' else 'certificate'}, or it is not reachable)")
            raise TransportError(f"cannot open a Zenoh session ({where}): {_short(exc)}{hint}") from None
        self._closed = False

    def publisher(self, key: str, qos: Qos) -> _Publisher:
        return _Publisher(self.session, key, qos)

    def probe(self, key: str) -> _Probe:
        return _Probe(self.session, key)

    def subscribe(self, key_expr: str, callback: SampleCallback) -> _Handle:
        def on_sample(sample: zenoh.Sample) -> None:
            callback(Sample(str(sample.key_expr), sample.payload.to_bytes(), time.monotonic_ns()))

        sub = self.session.declare_subscriber(key_expr, on_sample)
        return _Handle(sub.undeclare)

    def declare_token(self, key: str) -> _Handle:
        token = self.session.liveliness().declare_token(key)
        return _Handle(token.undeclare)

    def watch_tokens(self, key_expr: str, callback: TokenCallback) -> _Handle:
        def on_token(sample: zenoh.Sample) -> None:
            callback(str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT, time.monotonic_ns())

        sub = self.session.liveliness().declare_subscriber(key_expr, on_token, history=True)
        return _Handle(sub.undeclare)

    def describe(self) -> str:
        a = self.args
        text = f"zenoh mode={a.mode or 'peer'} connect={','.join(a.connect) or '-'} listen={','.join(a.listen) or self._listen}"
        if a.cfg:
            text += " cfg=" + ";".join(a.cfg)
        return text if self.security == "off" else f"{text} security={self.security}"

    @property
    def closed(self) -> bool:
        return self._closed or self.session.is_closed()

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        try:
            if not self.session.is_closed():
                self.session.close()
        except zenoh.ZError:
            pass

    def __enter__(self) -> "ZenohTransport":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def open_router(listen: list[str], connect: list[str] | None = None, cfg: list[str] | None = None,
                config_file: str | None = None) -> ZenohTransport:
    """The orchestrator's session: router mode, multicast scouting off, explicit endpoints; config_file:
    a base config (the run's security config, ``harness.transport.security``). A bad or busy endpoint
    is a ConfigError naming it (Zenoh's message shortened)."""
    try:
        return ZenohTransport(ZenohArgs(connect=list(connect or []), listen=list(listen), cfg=list(cfg or []),
                                        mode="router", config_file=config_file))
    except TransportConfigError:
        raise
    except ConfigError as exc:  # check_certificates: the file is the run's (transport.security_dir), not a flag's
        if exc.name != "--zenoh-config":
            raise
        raise ConfigError("the orchestrator's session config", config_file, exc.rule) from None
    except TransportError as exc:
        what = "--listen/--connect" + ("/transport.zenoh_cfg" if cfg else "")
        raise ConfigError(what, list(listen) + list(connect or []) + list(cfg or []),
                          f"the orchestrator's Zenoh session must open ({exc})") from None
