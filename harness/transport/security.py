"""Transport security of a run, as Zenoh config fragments built from the run's plan (pure: no zenoh,
no files, no randomness — credentials come in as arguments).

Modes (scenario ``transport.security``):

- ``off``: plain TCP, no authentication, no access control (any local process can join a run).
- ``acl``: every session authenticates with user/password (``transport/auth/usrpwd``; user = node
  name) and carries the run's access control (``access_control``). Zenoh's user/password scheme is
  one-way: the *accepting* side learns who connected; the connecting side cannot tell who it
  reached. So the topology is fixed: gossip off, nobody auto-connects; every node connects to the
  orchestrator's router (which accepts, so it identifies every node) and, for each pair of nodes
  exchanging control traffic, the actuator side listens and the other side connects to it
  (``direct_links``: the plant accepts the controller, so it identifies who sends it commands).
  A node without an accepting link has no listener at all.
- ``tls``: mutual TLS on every link (a CA, one certificate per node, CN = node name) and the same
  access control by certificate common name. Both ends of a TLS link identify each other, so every
  receiver enforces it on every link; gossip stays on (direct links form as without security).

Access control (``access_control``): default deny; one subject per peer identity; rule ``rig``:
every message kind on ``hil/<rig>/**`` is allowed for the run's identities; then one *deny* rule
per granted key for every identity that is not its publisher (explicit deny wins over allow in
Zenoh): only the controller may put on ``cmd/…``, only the plant (or the bridge) on
``sensors/…``, each node on its ``stats/<node>``, the clock exchange's client on its probes and its
server on its echoes, only node X may declare the liveliness token ``alive/X``, and only the
recorder may declare a subscriber of its readiness key ``hil-hears/<rig>/<recorder>`` (the key a node
waits to see subscribed before it announces readiness). Events are open
to every identity (their ``node`` field is not authenticated). In tls mode the subjects are
certificate common names and the block is the same in every session; in acl mode a peer that
connects to a session is its username there, a peer the session connects to is its Zenoh id (fixed
per run in every config: usrpwd tells the connecting side nothing). So the plant takes commands
only on the link the controller opened to it (not from the router's link), the controller takes
sensors only on its link to the plant, and the router drops commands from every other identity.
An unknown identity cannot connect at all (not in the acceptor's dictionary; no certificate from the
run's CA). Zenoh 1.10 applies the policies of one matching subject per link: subjects must never
overlap (a wildcard subject beside them silently switches the deny rules off — measured).

Schema verified on real sessions of eclipse-zenoh 1.10 (tests/unit/harness/transport/test_security_zenoh.py).
"""

from __future__ import annotations

import base64
import ipaddress
import re
from dataclasses import dataclass
from typing import Any, Literal, Mapping

from controller.errors import ConfigError
from harness.wire.clock_sync import clock_pair, echo_stream, probe_stream
from harness.wire.enums import Role
from harness.wire.plan import RunPlan
from harness.wire.topics import CMD, STATS, alive_key, hears_key, key

SecurityMode = Literal["off", "acl", "tls"]
MODES: tuple[str, ...] = ("off", "acl", "tls")
ORCHESTRATOR = str(Role.ORCHESTRATOR)

ACL_MESSAGES = ("put", "delete", "declare_subscriber", "query", "declare_queryable", "reply", "liveliness_token",
                "declare_liveliness_subscriber", "liveliness_query")
"""Every message kind Zenoh 1.10's access control filters."""

ACCEPTOR_ORDER = (Role.RECORDER, Role.PLANT, Role.BRIDGE, Role.LINK, Role.CONTROLLER)
"""acl mode: of two nodes linked directly, the one earlier here accepts: the recorder first (it is
ready before any other node starts, so each node's first messages already reach it), then the
actuator side."""

CONNECT_TIMEOUT_MS = 10_000
"""Secure sessions fail after this long if the router does not accept them (refused credentials)."""


@dataclass(frozen=True)
class Grant:
    """Only ``publishers`` may put on ``key`` (what = "put"), declare the token ``key`` ("token") or
    declare a subscriber of ``key`` ("subscribe")."""

    key: str
    publishers: tuple[str, ...]
    what: Literal["put", "token", "subscribe"] = "put"


GRANT_MESSAGES: dict[str, list[str]] = {"put": ["put", "delete"], "token": ["liveliness_token"],
                                        "subscribe": ["declare_subscriber"]}
"""The message kinds a grant's deny rule names, by ``Grant.what``."""


@dataclass(frozen=True)
class TlsMaterial:
    """PEM bytes of one identity: the run's CA certificate, its certificate (CN = its name), its key."""

    ca_pem: bytes
    cert_pem: bytes
    key_pem: bytes


def check_mode(mode: str) -> SecurityMode:
    if mode not in MODES:
        raise ConfigError("transport.security", mode, f"must be one of {', '.join(MODES)}")
    return mode  # type: ignore[return-value]


def identities(plan: RunPlan) -> tuple[str, ...]:
    """Who may be part of the run: the orchestrator and every node of the plan."""
    return (ORCHESTRATOR, *[n.name for n in plan.nodes])


def grants(plan: RunPlan) -> list[Grant]:
    """Who publishes what (module docstring), from the plan."""
    out = [Grant(plan.key(p.stream), (p.publisher,)) for p in plan.ports]
    out += [Grant(plan.key(STATS.stream(n.name)), (n.name,)) for n in plan.nodes]
    pair = clock_pair(plan)
    if pair is not None:
        client, server = pair
        out += [Grant(plan.key(probe_stream(server)), (client,)), Grant(plan.key(echo_stream(client)), (server,))]
    out += [Grant(alive_key(plan.rig, who), (who,), "token") for who in identities(plan)]
    # a node announces readiness once it knows a subscriber of its recorder's own key (NodeBase): only
    # the recorder may declare one, or a rogue could make the nodes believe they are recorded
    out += [Grant(hears_key(plan.rig, rec), (rec,), "subscribe") for rec in plan.recorders()]
    return out


def direct_links(plan: RunPlan) -> list[tuple[str, str]]:
    """acl mode: (acceptor, connector) for every pair of plan nodes with a stream between them, and
    between the recorder and every other node (it records every stream; with gossip off a Zenoh 1.10
    router forwards nothing between peers, so it needs a link to each publisher)."""
    roles = {n.name: n.role for n in plan.nodes}
    wanted: list[tuple[str, str]] = []
    for p in plan.ports:
        wanted += [(p.publisher, c) for c in p.consumers]
    for rec in plan.recorders():
        wanted += [(other, rec) for other in roles if other != rec]
    pairs: list[tuple[str, str]] = []
    for x, y in wanted:
        if x == y or x not in roles or y not in roles:
            continue
        a, b = sorted((x, y), key=lambda n: (_rank(roles[n]), n))
        if (a, b) not in pairs:
            pairs.append((a, b))
    return pairs


def _rank(role: str) -> int:
    return ACCEPTOR_ORDER.index(role) if role in ACCEPTOR_ORDER else len(ACCEPTOR_ORDER)


def _subject_id(who: str) -> str:
    return f"id:{who}"


def peers(plan: RunPlan, me: str) -> tuple[list[str], list[str]]:
    """acl mode: (identities that connect to ``me``, identities ``me`` connects to)."""
    links = direct_links(plan)
    nodes = [n.name for n in plan.nodes]
    if me == ORCHESTRATOR:
        return nodes, []
    accepted = [conn for acc, conn in links if acc == me]
    opened = [ORCHESTRATOR, *[acc for acc, conn in links if conn == me]]
    return accepted, opened


def access_control(plan: RunPlan, mode: SecurityMode, me: str | None = None,
                   zids: Mapping[str, str] | None = None) -> dict[str, Any]:
    """The ``access_control`` block of session ``me`` (module docstring).

    One subject per peer identity, never two that could match one link (Zenoh 1.10 applies the
    policies of one matching subject only: an overlapping wildcard would switch the deny rules off).
    tls: subjects by certificate common name, the same block in every session. acl: a peer that
    connects to ``me`` is matched by its username; a peer ``me`` connects to (whose username this
    side never learns) by its Zenoh id, fixed per run in every session's config (``zids``)."""
    if mode == "off":
        return {"enabled": False}
    ids = identities(plan)
    if mode == "tls":
        subjects: list[dict[str, Any]] = [{"id": _subject_id(w), "cert_common_names": [w]} for w in ids]
    else:
        if me is None or zids is None:
            raise ConfigError("access control", mode, "acl mode needs the session's identity and the run's zids")
        accepted, opened = peers(plan, me)
        subjects = [{"id": _subject_id(w), "usernames": [w]} for w in accepted]
        subjects += [{"id": _subject_id(w), "zids": [zids[w]]} for w in opened]
    known = {sub["id"] for sub in subjects}
    rules: list[dict[str, Any]] = [{"id": "rig", "permission": "allow", "flows": ["ingress", "egress"],
                                    "messages": list(ACL_MESSAGES), "key_exprs": [key(plan.rig, "**"), hears_key(plan.rig, "**")]}]
    policies: list[dict[str, Any]] = [{"id": "rig", "rules": ["rig"], "subjects": [sub["id"] for sub in subjects]}]
    for i, g in enumerate(grants(plan)):
        others = [_subject_id(w) for w in ids if w not in g.publishers and _subject_id(w) in known]
        if not others:
            continue
        rid = f"only-{'-'.join(g.publishers)}-{i}"
        rules.append({"id": rid, "permission": "deny", "flows": ["ingress"],
                      "messages": GRANT_MESSAGES[g.what],
                      "key_exprs": [g.key]})
        policies.append({"id": rid, "rules": [rid], "subjects": others})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects, "policies": policies}


def new_zid(rand_bits: int) -> str:
    """A Zenoh id from 128 random bits: lowercase hex, no leading zero (Zenoh's rule)."""
    return format((rand_bits & ((1 << 128) - 1)) | (1 << 127), "x")


def _b64(pem: bytes) -> str:
    return base64.b64encode(pem).decode("ascii")


def session_config(plan: RunPlan, mode: SecurityMode, name: str, *, zenoh_mode: str = "peer",
                   listen: list[str] | None = None, password: str | None = None, dictionary_file: str | None = None,
                   tls: TlsMaterial | None = None, zids: Mapping[str, str] | None = None) -> dict[str, Any]:
    """The Zenoh config of ``name``'s session (a node, or the orchestrator's router).

    Holds secrets (the password; the private key, base64): write it to a 0600 file, never log it.
    listen: this session's listen endpoints ([] = no listener); password: its usrpwd password (acl);
    dictionary_file: the user:password file of who may connect to it (acl, accepting sessions);
    tls: its certificate material (tls); zids: identity -> Zenoh id of every session of the run (acl)."""
    mode = check_mode(mode)
    if name not in identities(plan):
        raise ConfigError("security identity", name, f"must be one of {', '.join(identities(plan))}")
    conf: dict[str, Any] = {
        "mode": zenoh_mode,
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": mode != "acl"}},
        "listen": {"endpoints": list(listen or [])},
        "access_control": access_control(plan, mode, name, zids),
    }
    if mode == "acl":
        assert zids is not None  # access_control checked it
        conf["id"] = zids[name]
    if mode == "off":
        return conf
    conf["connect"] = {"timeout_ms": CONNECT_TIMEOUT_MS, "exit_on_failure": True}
    if mode == "acl":
        if not password:
            raise ConfigError("security password", "<missing>", f"acl mode needs a password for {name}")
        usrpwd: dict[str, Any] = {"user": name, "password": password}
        if dictionary_file is not None:
            usrpwd["dictionary_file"] = dictionary_file
        conf["transport"] = {"auth": {"usrpwd": usrpwd}, "link": {"protocols": ["tcp"]}}
    else:
        if tls is None:
            raise ConfigError("security certificate", "<missing>", f"tls mode needs a certificate for {name}")
        conf["transport"] = {"link": {"protocols": ["tls"], "tls": {
            "root_ca_certificate_base64": _b64(tls.ca_pem),
            "listen_certificate_base64": _b64(tls.cert_pem), "listen_private_key_base64": _b64(tls.key_pem),
            "connect_certificate_base64": _b64(tls.cert_pem), "connect_private_key_base64": _b64(tls.key_pem),
            "enable_mtls": True,
            # identity is the certificate's CN (checked by the access control), not the address it
            # answers on: multi-host runs need no certificate per IP address
            "verify_name_on_connect": False,
        }}}
    return conf


def scheme(mode: SecurityMode) -> str:
    """The endpoint protocol of a mode: tls/… for tls, tcp/… otherwise."""
    return "tls" if mode == "tls" else "tcp"


def with_scheme(endpoint: str, mode: SecurityMode) -> str:
    """``endpoint`` with the mode's protocol (tcp/127.0.0.1:7447 -> tls/127.0.0.1:7447 in tls mode)."""
    proto, sep, rest = endpoint.partition("/")
    if not sep:
        raise ConfigError("endpoint", endpoint, "must look like tcp/127.0.0.1:7447")
    want = scheme(mode)
    if proto in ("tcp", "tls") and proto != want:
        return f"{want}/{rest}"
    return endpoint


_DNS_LABEL = re.compile(r"[A-Za-z0-9](?:[A-Za-z0-9-]{0,61}[A-Za-z0-9])?")


def check_host(name: str, host: str) -> str:
    """``host`` if it is an IP address or a DNS name (RFC 1123 labels), else a ConfigError naming it."""
    try:
        ipaddress.ip_address(host)
        return host
    except ValueError:
        pass
    labels = host.split(".")
    if not host or len(host) > 253 or not all(_DNS_LABEL.fullmatch(label) for label in labels):
        raise ConfigError(name, host, "must be an IP address or a DNS name (letters, digits, '-' and '.', "
                                      "e.g. 10.0.0.7 or plant.lab)")
    return host


@dataclass(frozen=True)
class Endpoint:
    """A parsed Zenoh endpoint ``<proto>/<host>:<port>[?metadata][#config]`` (IPv6 hosts in brackets)."""

    proto: str
    host: str
    port: int

    @property
    def loopback(self) -> bool:
        """True for 127.x, ::1 and localhost: reachable from this host only."""
        if self.host == "localhost":
            return True
        try:
            return ipaddress.ip_address(self.host).is_loopback
        except ValueError:
            return False

    @property
    def unspecified(self) -> bool:
        """True for 0.0.0.0 and ::: a listener on every address, not an address to connect to."""
        try:
            return ipaddress.ip_address(self.host).is_unspecified
        except ValueError:
            return False


def parse_endpoint(name: str, endpoint: str) -> Endpoint:
    """``endpoint`` split into protocol, host and port; a ConfigError naming ``name`` and the value if
    it is not ``PROTO/HOST:PORT`` with a valid host and a port in 0..65535."""
    form = "must be PROTO/HOST:PORT, e.g. tcp/10.0.0.7:7450 (IPv6: tcp/[fd00::7]:7450)"
    proto, sep, rest = endpoint.partition("/")
    address = re.split(r"[?#]", rest, maxsplit=1)[0]
    host, colon, port = address.rpartition(":")
    if not sep or not proto or not colon or not port.isdigit():
        raise ConfigError(name, endpoint, form)
    if host.startswith("[") and host.endswith("]"):
        host = host[1:-1]
        try:
            ipaddress.IPv6Address(host)
        except ValueError:
            raise ConfigError(name, endpoint, f"{form}: {host!r} is not an IPv6 address") from None
    elif ":" in host:
        raise ConfigError(name, endpoint, f"{form}: an IPv6 host goes in brackets")
    else:
        try:
            check_host(name, host)
        except ConfigError as exc:
            raise ConfigError(name, endpoint, f"{form}: its host {exc.rule}") from None
    if int(port) > 65535:
        raise ConfigError(name, endpoint, f"{form}: the port must be 0..65535")
    return Endpoint(proto, host, int(port))


def endpoint_port(endpoint: str) -> int | None:
    """The port of ``endpoint`` (``parse_endpoint``); None for one it does not read (Zenoh judges those)."""
    try:
        return parse_endpoint("endpoint", endpoint).port
    except ConfigError:
        return None


def check_endpoint(name: str, endpoint: str, mode: SecurityMode, *, connected_to: bool) -> Endpoint:
    """``endpoint`` parsed (``parse_endpoint``) and checked for ``mode``: its protocol is the mode's
    (tcp/ for acl, tls/ for tls); ``connected_to``: other sessions connect to exactly this endpoint
    (an acl direct link, the router), so it needs a real port and an address, not 0.0.0.0 or ::."""
    ep = parse_endpoint(name, endpoint)
    want = scheme(mode)
    if ep.proto != want:
        raise ConfigError(name, endpoint, f"must use the {want}/ protocol in {mode} mode (e.g. "
                                          f"{want}/{endpoint.partition('/')[2]})")
    if connected_to and ep.port == 0:
        raise ConfigError(name, endpoint, "must name a port (1..65535): other nodes connect to this endpoint")
    if connected_to and ep.unspecified:
        raise ConfigError(name, endpoint, "must name an address other nodes can connect to, not 0.0.0.0 or ::")
    return ep


def listening_nodes(plan: RunPlan, mode: SecurityMode) -> list[str]:
    """The plan's nodes that listen: acl, the accepting side of a direct link (``direct_links``; the
    others have no listener); tls, every node."""
    if mode == "acl":
        return sorted({a for a, _ in direct_links(plan)})
    return [n.name for n in plan.nodes] if mode == "tls" else []


def redacted(conf: dict[str, Any]) -> dict[str, Any]:
    """A copy of a session config with every secret replaced by "<redacted>" (for display)."""
    def walk(v: Any, k: str = "") -> Any:
        if isinstance(v, dict):
            return {kk: walk(vv, kk) for kk, vv in v.items()}
        if isinstance(v, list):
            return [walk(x) for x in v]
        if k == "password" or k.endswith("private_key_base64"):
            return "<redacted>"
        return v

    return walk(conf)


def cmd_keys(plan: RunPlan) -> list[str]:
    """The command keys of the plan (what the rogue-session tests attack)."""
    return [plan.key(p.stream) for p in plan.ports if p.topic == CMD.name]
