"""Transport security on real Zenoh sessions (eclipse-zenoh 1.10): the run's configs as the orchestrator
writes them, a router, a plant and a controller session — and rogue sessions.

What is shown, per mode: the controller's commands reach the plant and the plant's sensors reach the
controller; a rogue holding *valid* credentials of another identity (the plant's password; the
orchestrator's certificate) has its puts on ``cmd/…`` and ``sensors/…`` dropped by the receiving
side, whether it goes through the router or links to the plant directly (TLS gossip); a session
without valid credentials cannot connect at all. The same rogue in mode "off" does reach the plant
(the test can fail). Waits are on conditions; "nothing arrived" is judged after a marker sent later
by the legitimate publisher has arrived, plus a grace period.
"""

from __future__ import annotations

import json
import threading
from pathlib import Path
from typing import Iterator

import pytest

from controller.errors import TransportError
from harness.run.plan import build_plan
from harness.run.security import SecurityFiles, prepare_security
from harness.scenario import Scenario
from harness.transport.certs import CertificateAuthority
from harness.transport.security import access_control, grants, session_config, with_scheme
from harness.transport.zenoh_backend import ZenohArgs, ZenohTransport, on_free_port, open_router
from harness.wire.plan import standard_plan
from harness.wire.topics import Qos, hears_key, key

from tests.conftest import unique_rig, wait_for

GRACE_S = 0.5


class Inbox:
    def __init__(self, transport: ZenohTransport, key_expr: str) -> None:
        self.got: list[bytes] = []
        self._lock = threading.Lock()
        self.handle = transport.subscribe(key_expr, self._on)

    def _on(self, sample) -> None:  # type: ignore[no-untyped-def]
        with self._lock:
            self.got.append(sample.payload)

    def has(self, payload: bytes) -> bool:
        with self._lock:
            return payload in self.got

    def rogue(self) -> list[bytes]:
        with self._lock:
            return [p for p in self.got if p.startswith(b"rogue")]


class Rig:
    """Router + plant + controller sessions of one run's security files."""

    def __init__(self, tmp: Path, mode: str, record: bool = False) -> None:
        self.rig = unique_rig("sec")
        self.plan = standard_plan(self.rig) if not record else build_plan(Scenario(rig=self.rig).resolved(), record=True)
        self.mode = mode
        self.files: SecurityFiles = prepare_security(self.plan, mode, tmp / "security")
        cfg = str(self.files.configs["orchestrator"]) if mode != "off" else None
        self.router, ep = on_free_port(lambda e: open_router([with_scheme(e, mode)], config_file=cfg))  # type: ignore
        self.router_ep = with_scheme(ep, mode)
        self.sessions: list[ZenohTransport] = [self.router]
        self.plant = self.node("plant")
        self.controller = self.node("controller")
        self.cmd = key(self.rig, "cmd/wheel_torque")
        self.sensors = key(self.rig, "sensors/wheels")
        self.events = key(self.rig, "events")

    def node(self, name: str) -> ZenohTransport:
        if self.mode == "off":
            t = ZenohTransport(ZenohArgs(connect=[self.router_ep]))
        else:
            t = ZenohTransport(ZenohArgs(config_file=str(self.files.configs[name]),
                                         connect=[self.router_ep, *self.files.connect.get(name, [])]))
        self.sessions.append(t)
        return t

    def session(self, conf: dict, connect: list[str], tmp: Path, name: str) -> ZenohTransport:
        path = tmp / f"{name}.json5"
        path.write_text(json.dumps(conf))
        t = ZenohTransport(ZenohArgs(config_file=str(path), connect=connect))
        self.sessions.append(t)
        return t

    def close(self) -> None:
        for s in reversed(self.sessions):
            s.close()


@pytest.fixture
def make_rig(tmp_path: Path) -> Iterator:  # type: ignore[type-arg]
    rigs: list[Rig] = []

    def make(mode: str, record: bool = False) -> Rig:
        r = Rig(tmp_path, mode, record)
        rigs.append(r)
        return r

    yield make
    for r in rigs:
        r.close()


def exchange(r: Rig, rogues: list[ZenohTransport], reach: tuple[bool, ...] | None = None) -> tuple[Inbox, Inbox, Inbox]:
    """Legit traffic both ways, then rogue puts on cmd, sensors and events, then legit markers; returns
    the plant's cmd and events inboxes and the controller's sensors inbox once the markers arrived
    (+ grace). The rogue's events reaching the plant prove it had a path there: only the access
    control stops its commands. ``reach``: which rogues must have such a path (default: all)."""
    at_plant, at_controller = Inbox(r.plant, r.cmd), Inbox(r.controller, r.sensors)
    events = Inbox(r.plant, r.events)
    pub_cmd = r.controller.publisher(r.cmd, Qos.RELIABLE)
    pub_sens = r.plant.publisher(r.sensors, Qos.RELIABLE)

    def legit(tag: bytes) -> bool:
        pub_cmd.put(b"cmd-" + tag)
        pub_sens.put(b"sens-" + tag)
        return at_plant.has(b"cmd-" + tag) and at_controller.has(b"sens-" + tag)

    wait_for(lambda: legit(b"hello"), 20.0, "the controller's commands at the plant and the plant's sensors at the "
                                             "controller")
    pubs = [(i, what, rogue.publisher(k, Qos.RELIABLE)) for i, rogue in enumerate(rogues)
            for what, k in ((b"cmd", r.cmd), (b"sens", r.sensors), (b"event", r.events))]

    def rogue_puts() -> bool:
        for i, what, pub in pubs:
            pub.put(b"rogue-%d-%s" % (i, what))
        return all(events.has(b"rogue-%d-event" % i) for i in range(len(rogues)) if reach is None or reach[i])

    wait_for(rogue_puts, 20.0, "the rogue's events at the plant (its path there)")
    wait_for(lambda: legit(b"after"), 20.0, "the markers sent after the rogue's puts")
    threading.Event().wait(GRACE_S)  # a rogue put still in flight on another path would show up by now
    return at_plant, at_controller, events


def rogue_config(r: Rig, identity: str, mode: str = "peer") -> dict:
    """A rogue holding ``identity``'s credentials (its config file), without its listen endpoints."""
    conf = json.loads(r.files.configs[identity].read_text())
    conf["mode"] = mode
    conf["listen"] = {"endpoints": []}
    conf.pop("id", None)  # its own Zenoh id (two sessions with one id cannot both join)
    conf.pop("access_control", None)  # the attacker keeps the credentials, not the victim's rules
    if r.mode == "acl":
        conf["transport"]["auth"]["usrpwd"].pop("dictionary_file", None)
    return conf


def test_off_lets_a_rogue_reach_the_plant(make_rig, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    r = make_rig("off")
    rogues = [ZenohTransport(ZenohArgs(connect=[r.router_ep])), ZenohTransport(ZenohArgs(connect=[r.router_ep],
                                                                                        mode="client"))]
    r.sessions += rogues
    at_plant, at_controller, _ = exchange(r, rogues)
    assert set(at_plant.rogue()) == {b"rogue-0-cmd", b"rogue-1-cmd"}  # the positive control: it can fail
    assert set(at_controller.rogue()) == {b"rogue-0-sens", b"rogue-1-sens"}


def test_acl_drops_puts_of_a_session_with_another_identitys_password(make_rig, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    """Rogues authenticated as "plant" (its password): a peer and a client of the router. The router
    identifies them (it accepted them) and drops their commands; their events get through."""
    r = make_rig("acl")
    rogues = [r.session(rogue_config(r, "plant", m), [r.router_ep], tmp_path, f"rogue-{m}") for m in ("peer", "client")]
    # the peer rogue has no path to the plant at all (gossip off: the router forwards nothing between peers)
    at_plant, at_controller, events = exchange(r, rogues, reach=(False, True))
    assert not events.has(b"rogue-0-event")
    assert at_plant.rogue() == []
    # the router takes the client rogue's sensors (its password is the plant's) and forwards them, but
    # the controller takes sensors only on its own link to the plant, never from the router's link
    assert at_controller.rogue() == []


def test_acl_refuses_sessions_without_valid_credentials(make_rig, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    r = make_rig("acl")
    plant_ep = r.files.listen["plant"][0]
    wrong = rogue_config(r, "controller")
    wrong["transport"]["auth"]["usrpwd"]["password"] = "not-the-password"
    wrong["connect"]["timeout_ms"] = 1500
    for name, conf, connect in (
        ("wrong-password", wrong, [r.router_ep]),
        ("no-credentials", {"mode": "peer", "connect": {"timeout_ms": 1500, "exit_on_failure": True},
                            "listen": {"endpoints": []}}, [r.router_ep]),
        # valid credentials, but not of an identity allowed to link to the plant (only the controller is)
        ("plant-credentials-at-the-plant", {**rogue_config(r, "plant"), "connect": {"timeout_ms": 1500,
                                                                                   "exit_on_failure": True}},
         [plant_ep]),
    ):
        with pytest.raises(TransportError, match="security acl|Unable to connect"):
            r.session(conf, connect, tmp_path, name)


def test_tls_drops_puts_of_a_session_with_another_identitys_certificate(make_rig, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    """Rogues holding the orchestrator's certificate: a peer (gossip links it to the plant and the
    controller directly, so the receivers themselves must drop its puts) and a client of the router."""
    r = make_rig("tls")
    rogues = [r.session(rogue_config(r, "orchestrator", m), [r.router_ep], tmp_path, f"rogue-{m}")
              for m in ("peer", "client")]
    at_plant, at_controller, _ = exchange(r, rogues)
    assert at_plant.rogue() == [] and at_controller.rogue() == []


def test_tls_refuses_a_certificate_from_another_ca(make_rig, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    from harness.transport.security import TlsMaterial

    r = make_rig("tls")
    other = CertificateAuthority("someone else's CA")
    issued = other.issue("controller")  # the right name, the wrong CA
    conf = session_config(r.plan, "tls", "controller", listen=[],
                          tls=TlsMaterial(other.cert_pem, issued.cert_pem, issued.key_pem))
    conf["connect"]["timeout_ms"] = 1500
    with pytest.raises(TransportError, match="security tls|Unable to connect"):
        r.session(conf, [r.router_ep], tmp_path, "foreign")


def _denied(acl: dict) -> dict[str, list[str]]:
    return {rule["key_exprs"][0]: pol["subjects"] for rule in acl["rules"] if rule["permission"] == "deny"
            for pol in acl["policies"] if pol["rules"] == [rule["id"]]}


def test_the_access_control_block_names_every_grant_of_the_plan() -> None:
    plan = standard_plan("r")
    acl = access_control(plan, "tls")
    denied = _denied(acl)
    assert denied["hil/r/cmd/wheel_torque"] == ["id:orchestrator", "id:plant"]
    assert denied["hil/r/sensors/wheels"] == ["id:orchestrator", "id:controller"]
    assert denied["hil/r/clock/probe/plant"] == ["id:orchestrator", "id:plant"]
    assert denied["hil/r/alive/orchestrator"] == ["id:plant", "id:controller"]
    assert {g.key for g in grants(plan)} == set(denied)
    assert acl["default_permission"] == "deny" and access_control(plan, "off") == {"enabled": False}
    assert [s["cert_common_names"] for s in acl["subjects"]] == [["orchestrator"], ["plant"], ["controller"]]


def test_acl_subjects_are_usernames_of_who_connects_and_zids_of_who_is_connected_to() -> None:
    plan = standard_plan("r")
    zids = {"orchestrator": "a" * 32, "plant": "b" * 32, "controller": "c" * 32}
    router = access_control(plan, "acl", "orchestrator", zids)
    assert router["subjects"] == [{"id": "id:plant", "usernames": ["plant"]},
                                  {"id": "id:controller", "usernames": ["controller"]}]
    plant = access_control(plan, "acl", "plant", zids)
    assert plant["subjects"] == [{"id": "id:controller", "usernames": ["controller"]},
                                 {"id": "id:orchestrator", "zids": ["a" * 32]}]
    assert _denied(plant)["hil/r/cmd/wheel_torque"] == ["id:orchestrator"]  # commands: the controller's link only
    controller = access_control(plan, "acl", "controller", zids)
    assert controller["subjects"] == [{"id": "id:orchestrator", "zids": ["a" * 32]},
                                      {"id": "id:plant", "zids": ["b" * 32]}]
    assert _denied(controller)["hil/r/sensors/wheels"] == ["id:orchestrator"]
    for acl in (router, plant, controller):  # never a wildcard subject (it would switch the deny rules off)
        assert all(len(s) == 2 for s in acl["subjects"])


@pytest.mark.parametrize("mode", ["acl", "tls"])
def test_only_the_recorder_may_make_a_node_believe_it_is_heard(make_rig, tmp_path: Path, mode: str) -> None:  # type: ignore[no-untyped-def]
    """A node announces readiness once it knows a subscriber of ``hil-hears/<rig>/<recorder>`` (NodeBase).
    A rogue with the controller's credentials declares one: the plant's probe must not see it, although the
    same rogue's subscriber of a key of the rig does reach the plant (its path there); the recorder's does."""
    r = make_rig(mode, record=True)
    assert "recorder" in [n.name for n in r.plan.nodes]
    rogue = r.session(rogue_config(r, "controller", "client"), [r.router_ep], tmp_path, "rogue")
    hears = r.plant.probe(hears_key(r.rig, "recorder"))
    path = r.plant.probe(key(r.rig, "rogue/path"))
    rogue.subscribe(hears_key(r.rig, "recorder"), lambda s: None)
    rogue.subscribe(key(r.rig, "rogue/path"), lambda s: None)  # declared after: seen means the first came too
    wait_for(path.heard, 20.0, "the rogue's subscriber of a rig key at the plant")
    threading.Event().wait(GRACE_S)
    assert not hears.heard()
    recorder = r.node("recorder")
    recorder.subscribe(hears_key(r.rig, "recorder"), lambda s: None)
    wait_for(hears.heard, 20.0, "the recorder's own key subscribed, seen by the plant")


def test_a_session_says_what_it_secures_and_never_shows_a_secret(make_rig) -> None:  # type: ignore[no-untyped-def]
    from harness.transport.zenoh_backend import security_of, zenoh_config

    for mode in ("acl", "tls"):
        r = make_rig(mode)
        conf = zenoh_config(ZenohArgs(config_file=str(r.files.configs["plant"])))
        assert security_of(conf) == mode
        text = r.plant.describe()
        assert f"security={mode}" in text and "listen=" in text
        secret = json.loads(r.files.configs["plant"].read_text())["transport"]
        for s in (secret.get("auth", {}).get("usrpwd", {}).get("password"),
                  secret.get("link", {}).get("tls", {}).get("listen_private_key_base64")):
            assert s is None or s not in text
    assert security_of(zenoh_config(ZenohArgs())) == "off"
    with ZenohTransport(ZenohArgs(listen=["tcp/127.0.0.1:0"])) as plain:
        assert "security=" not in plain.describe()


@pytest.mark.parametrize("mode", ["acl", "tls"])
def test_a_node_refuses_another_identitys_config(tmp_path: Path, mode: str) -> None:
    """`tarc-hil node plant --zenoh-config DIR/recorder.json5`: with the recorder's credentials the access
    control takes the session for the recorder and drops the plant's token, so the node said it was
    ready, waited for a start that never came and exited 0 on the orchestrator's failure stop. It is a
    configuration error before any session opens, naming the file and whose credentials it holds."""
    from controller.errors import ConfigError
    from harness.transport.zenoh_backend import check_identity, identity_of, zenoh_config

    files = prepare_security(standard_plan("idr", record=True), mode, tmp_path / "b")
    for who in ("plant", "recorder", "orchestrator"):
        conf = zenoh_config(ZenohArgs(config_file=str(files.configs[who])))
        assert identity_of(conf) == who
        check_identity(conf, who, str(files.configs[who]))
    wrong = str(files.configs["recorder"])
    with pytest.raises(ConfigError) as e:
        check_identity(zenoh_config(ZenohArgs(config_file=wrong)), "plant", wrong)
    assert f"--zenoh-config={wrong!r}" in str(e.value) and "it holds recorder's" in str(e.value)
    assert identity_of(zenoh_config(ZenohArgs())) is None


def test_an_expired_certificate_is_named_before_any_handshake(tmp_path: Path) -> None:
    """A bundle is valid 7 days. A week later the orchestrator's router opened with its expired
    certificate and every node failed a 10 s connect timeout, "the router may have refused this
    session's certificate"; a node's own expired certificate gave the same. Both are configuration
    errors naming the file and the expiry, before a session opens."""
    import time

    from controller.errors import ConfigError
    from harness.transport.certs import validity_problem
    from harness.transport.security import TlsMaterial

    plan = standard_plan("exp")
    ca = CertificateAuthority("expiring CA", days=0)  # valid until now: expired a moment later
    paths = {}
    for who in ("orchestrator", "plant"):
        issued = ca.issue(who)
        conf = session_config(plan, "tls", who, zenoh_mode="router" if who == "orchestrator" else "peer",
                              tls=TlsMaterial(ca.cert_pem, issued.cert_pem, issued.key_pem))
        paths[who] = tmp_path / f"{who}.json5"
        paths[who].write_text(json.dumps(conf))
    while validity_problem(ca.cert_pem) is None:
        time.sleep(0.1)
    t0 = time.monotonic()
    with pytest.raises(ConfigError) as e:
        ZenohTransport(ZenohArgs(config_file=str(paths["plant"]), connect=["tls/127.0.0.1:7447"]))
    assert f"--zenoh-config={str(paths['plant'])!r}: its TLS certificate expired on" in str(e.value)
    with pytest.raises(ConfigError, match="the orchestrator's session config=.*: its TLS certificate expired on"):
        open_router(["tls/127.0.0.1:0"], config_file=str(paths["orchestrator"]))
    assert time.monotonic() - t0 < 5.0
    fresh = CertificateAuthority("fresh CA")
    assert validity_problem(fresh.cert_pem) is None
    import datetime

    early = datetime.datetime.now(datetime.timezone.utc) - datetime.timedelta(hours=1)
    assert "is not valid before" in (validity_problem(fresh.cert_pem, early) or "")
