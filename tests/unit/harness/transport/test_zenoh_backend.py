"""harness.transport.zenoh_backend: config building, flags, QoS, sessions; and what no core may import."""

from __future__ import annotations

import argparse
import json
import socket
import subprocess
import sys
import threading
import time

import pytest
import zenoh

from controller.errors import ConfigError, TransportError
from harness.cli.common import add_zenoh_flags, zenoh_args_from
from harness.scenario import TransportSection
from harness.transport.zenoh_backend import (
    TransportConfigError,
    ZenohArgs,
    ZenohTransport,
    free_tcp_endpoint,
    on_free_port,
    open_router,
    parse_cfg_item,
    zenoh_config,
)
from harness.wire.topics import Qos


def _get(conf: zenoh.Config, path: str) -> object:
    return json.loads(conf.get_json(path))


# ----------------------------------------------------------------------------- config
def test_scouting_off_and_endpoints() -> None:
    conf = zenoh_config(ZenohArgs(connect=["tcp/127.0.0.1:7447"], listen=["tcp/127.0.0.1:7448"]))
    assert _get(conf, "scouting/multicast/enabled") is False
    assert _get(conf, "connect/endpoints") == ["tcp/127.0.0.1:7447"]
    assert _get(conf, "listen/endpoints") == ["tcp/127.0.0.1:7448"]
    assert _get(conf, "mode") == "peer"


def test_default_listen_is_loopback_when_connecting_to_loopback() -> None:
    conf = zenoh_config(ZenohArgs(connect=["tcp/127.0.0.1:7447"]))
    assert _get(conf, "listen/endpoints") == ["tcp/127.0.0.1:0"]
    conf = zenoh_config(ZenohArgs(connect=["tcp/localhost:7447", "tcp/[::1]:7447"]))
    assert _get(conf, "listen/endpoints") == ["tcp/127.0.0.1:0"]
    # a remote endpoint: keep Zenoh's own default (do not pin to loopback)
    conf = zenoh_config(ZenohArgs(connect=["tcp/10.0.0.2:7447"]))
    assert _get(conf, "listen/endpoints") != ["tcp/127.0.0.1:0"]


def test_cfg_insert_and_mode() -> None:
    conf = zenoh_config(ZenohArgs(cfg=["transport/unicast/max_links:2", "scouting/multicast/enabled:true"],
                                  mode="client"))
    assert _get(conf, "transport/unicast/max_links") == 2
    assert _get(conf, "scouting/multicast/enabled") is True  # --cfg wins over the default
    assert _get(conf, "mode") == "client"


@pytest.mark.parametrize(
    "args, shown",
    [
        (ZenohArgs(cfg=["nocolon"]), "nocolon"),
        (ZenohArgs(cfg=["transport/unicast/max_links:"]), "max_links"),
        (ZenohArgs(cfg=["listen/endpoints:[oops"]), "[oops"),
        (ZenohArgs(cfg=["no/such/key:1"]), "no/such/key:1"),
        (ZenohArgs(connect=["bogus"]), "bogus"),
        (ZenohArgs(listen=["tcp/127.0.0.1:7447", "nonsense"]), "nonsense"),
        (ZenohArgs(mode="banana"), "banana"),
        (ZenohArgs(config_file="/nonexistent/z.json5"), "/nonexistent/z.json5"),
    ],
)
def test_bad_values_raise_transport_error_naming_them(args: ZenohArgs, shown: str) -> None:
    with pytest.raises(TransportError) as info:
        zenoh_config(args)
    assert shown in str(info.value)
    assert isinstance(info.value, ConfigError)  # configuration phase: the node exits with code 2
    assert isinstance(info.value, TransportConfigError)


def test_config_file(tmp_path) -> None:
    good = tmp_path / "z.json5"
    good.write_text('{ // comments are fine in JSON5\n mode: "peer", transport: { unicast: { max_links: 3 } } }')
    conf = zenoh_config(ZenohArgs(config_file=str(good), connect=["tcp/127.0.0.1:7000"]))
    assert _get(conf, "transport/unicast/max_links") == 3
    assert _get(conf, "scouting/multicast/enabled") is False
    assert _get(conf, "connect/endpoints") == ["tcp/127.0.0.1:7000"]
    bad = tmp_path / "bad.json5"
    bad.write_text("{ mode: ")
    with pytest.raises(TransportConfigError) as info:
        zenoh_config(ZenohArgs(config_file=str(bad)))
    assert str(bad) in str(info.value)


def test_parse_cfg_item_splits_at_first_colon() -> None:
    assert parse_cfg_item('connect/endpoints:["tcp/127.0.0.1:7447"]') == ("connect/endpoints", '["tcp/127.0.0.1:7447"]')


def test_flags_round_trip_and_scenario_merge() -> None:
    p = argparse.ArgumentParser()
    add_zenoh_flags(p)
    ns = p.parse_args(["--connect", "tcp/127.0.0.1:1", "--connect", "tcp/127.0.0.1:2", "--listen", "tcp/127.0.0.1:3",
                       "--zenoh-config", "f.json5", "--cfg", "a/b:1", "--zenoh-mode", "client"])
    args = zenoh_args_from(ns)
    assert args == ZenohArgs(connect=["tcp/127.0.0.1:1", "tcp/127.0.0.1:2"], listen=["tcp/127.0.0.1:3"],
                             config_file="f.json5", cfg=["a/b:1"], mode="client")
    empty = zenoh_args_from(p.parse_args([]))
    assert empty == ZenohArgs()
    merged = ZenohArgs(connect=["tcp/127.0.0.1:1"]).with_transport(
        TransportSection(connect=["tcp/127.0.0.1:9"], listen=["tcp/127.0.0.1:8"], mode="peer"))
    assert merged.connect == ["tcp/127.0.0.1:1", "tcp/127.0.0.1:9"]
    assert merged.listen == ["tcp/127.0.0.1:8"]
    assert merged.mode == "peer"
    # with a config file, the file decides the mode unless the flag does
    assert ZenohArgs(config_file="f.json5").with_transport(TransportSection()).mode is None


def test_the_scenarios_zenoh_cfg_reaches_every_session_and_a_flag_still_wins() -> None:
    tr = TransportSection(zenoh_cfg=["transport/unicast/lowlatency:true", "transport/unicast/qos/enabled:false",
                                     "transport/unicast/max_links:2"])
    merged = ZenohArgs(cfg=["transport/unicast/max_links:3"]).with_transport(tr)
    assert merged.cfg == [*tr.zenoh_cfg, "transport/unicast/max_links:3"]
    conf = zenoh_config(merged)
    assert _get(conf, "transport/unicast/lowlatency") is True and _get(conf, "transport/unicast/qos/enabled") is False
    assert _get(conf, "transport/unicast/max_links") == 3  # the node's own --cfg flag comes last
    assert _get(conf, "scouting/multicast/enabled") is False
    with pytest.raises(TransportConfigError, match="no/such/key"):  # Zenoh itself judges the path and the value
        zenoh_config(ZenohArgs().with_transport(TransportSection(zenoh_cfg=["no/such/key:1"])))


@pytest.mark.parametrize("item, rule", [
    ("nocolon", "KEY:VALUE"), ("transport/unicast/lowlatency:", "KEY:VALUE"), (":true", "KEY:VALUE"),
    ("mode:\"client\"", "transport.mode"), ('connect/endpoints:["tcp/10.0.0.1:7447"]', "transport.connect"),
    ("/listen/endpoints:[]", "transport.listen"), ("scouting/multicast/enabled:true", "never meet"),
    ("//mode/:\"router\"", "transport.mode"), ('id:"ab"', "its own"), ("access_control/enabled:false", "transport.security"),
    ('transport/auth/usrpwd/user:"x"', "transport.security"), ('transport/link/tls/root_ca_certificate:"x"', "transport.security"),
    ('transport/link/protocols:["tcp"]', "transport.security"), ("adminspace/enabled:true", "admin space"),
])
def test_zenoh_cfg_refuses_malformed_items_and_the_harnesss_own_settings(item: str, rule: str) -> None:
    with pytest.raises(ConfigError, match="transport.zenoh_cfg") as info:
        TransportSection(zenoh_cfg=[item])
    assert rule in str(info.value) and item in str(info.value)


def test_free_tcp_endpoint_is_bindable() -> None:
    ep = free_tcp_endpoint()
    assert ep.startswith("tcp/127.0.0.1:")
    port = int(ep.rsplit(":", 1)[1])
    with socket.socket() as s:
        s.bind(("127.0.0.1", port))


# ----------------------------------------------------------------------------- sessions
def test_transport_delivers_its_own_puts_and_closes_idempotently() -> None:
    tr, ep = on_free_port(lambda e: ZenohTransport(ZenohArgs(listen=[e])))
    got: list[bytes] = []
    arrived = threading.Event()

    def cb(sample) -> None:
        got.append(sample.payload)
        arrived.set()

    try:
        tr.subscribe("hil/unit/stats/n", cb)
        tr.publisher("hil/unit/stats/n", Qos.LIFECYCLE).put(b"one")
        assert arrived.wait(5.0)
        assert got == [b"one"]
        assert ep in tr.describe()
    finally:
        tr.close()
        tr.close()
    assert tr.closed


def test_a_probe_of_a_fresh_session_is_heard_only_by_a_remote_subscriber_and_then_puts_arrive() -> None:
    """A fresh session learns remote subscriptions shortly after it opens (a put before that may
    reach nobody): once its probe is heard, a put arrives. Its own subscribers never count; a key
    nobody else subscribes to stays unheard."""
    router, ep = on_free_port(lambda e: open_router([e]))
    got: list[bytes] = []
    arrived = threading.Event()

    def cb(sample) -> None:
        got.append(sample.payload)
        arrived.set()

    node = None
    try:
        router.subscribe("hil/unit/stats/**", cb)
        node = ZenohTransport(ZenohArgs(connect=[ep], listen=[free_tcp_endpoint()]))
        node.subscribe("hil/unit/**", lambda s: None)  # its own: matches both keys below, counts for neither
        probe = node.probe("hil/unit/stats/n")
        deadline = time.monotonic() + 5.0
        while not probe.heard() and time.monotonic() < deadline:
            time.sleep(0.002)
        assert probe.heard()
        node.publisher("hil/unit/stats/n", Qos.LIFECYCLE).put(b"heard")
        assert arrived.wait(5.0) and got == [b"heard"]
        assert not node.probe("hil/unit/nobody").heard()
        probe.close()
        probe.close()  # idempotent
        assert not probe.heard()  # undeclared: its matching status is gone with it
    finally:
        if node is not None:
            node.close()
        router.close()


def test_open_session_reports_unusable_endpoint() -> None:
    with socket.socket() as s:  # a port in use by someone else
        s.bind(("127.0.0.1", 0))
        s.listen(1)
        port = s.getsockname()[1]
        with pytest.raises(TransportError) as info:
            ZenohTransport(ZenohArgs(listen=[f"tcp/127.0.0.1:{port}"]))
    assert str(port) in str(info.value)
    assert " at /" not in str(info.value)  # Zenoh's Rust source paths are cut


def test_cores_do_not_import_zenoh() -> None:
    code = ("import sys, controller, plant_emulator, harness.wire, harness.sim, harness.scenario, harness.evaluate, "
            "harness.nodes.base, harness.transport.memory, harness.run.lockstep; "
            "bad = [m for m in sys.modules if m.startswith('zenoh')]; "
            "assert not bad, bad")
    subprocess.run([sys.executable, "-c", code], check=True, timeout=60)


def test_loop_publishers_never_block() -> None:
    """Control traffic, heartbeats and events sent from inside a node's loop are DROP (a blocked put
    can stall Zenoh 1.x for seconds); only RELIABLE (shutdown, the orchestrator's events) blocks."""
    tr, _ = on_free_port(lambda e: ZenohTransport(ZenohArgs(listen=[e])))
    try:
        cc = {q: tr.publisher(f"hil/unit/{q}", q)._pub.congestion_control for q in Qos}
        assert cc[Qos.CONTROL] == zenoh.CongestionControl.DROP
        assert cc[Qos.LIFECYCLE] == zenoh.CongestionControl.DROP
        assert cc[Qos.RELIABLE] == zenoh.CongestionControl.BLOCK
    finally:
        tr.close()


def test_a_value_zenoh_cannot_parse_is_named_without_the_parsers_debug_dump(tmp_path, capsys: pytest.CaptureFixture[str]) -> None:  # type: ignore[no-untyped-def]
    from harness.cli.main import main

    with pytest.raises(TransportConfigError) as info:
        zenoh_config(ZenohArgs(cfg=["transport/unicast/max_links:abc"]))
    text = str(info.value)
    assert "not JSON5 (at line 1, column 1: expected array, boolean, null, number, object, or string" in text
    assert "Json5Err" not in text and "Location" not in text
    # a JSON5 value Zenoh refuses for its type or variant: Zenoh's own reason, unwrapped
    for item, reason in (('mode:"bogus"', "unknown variant `bogus`, expected one of `router`, `peer`, `client`"),
                         ("scouting/multicast/enabled:1", "invalid type: integer `1`, expected a boolean")):
        with pytest.raises(TransportConfigError) as bad:
            zenoh_config(ZenohArgs(cfg=[item]))
        assert str(bad.value).endswith(f"rejected by Zenoh at config path {item.split(':')[0]!r}: {reason}")
    with pytest.raises(TransportConfigError) as file_error:  # a config file: the same, and no source path
        bad_file = tmp_path / "bad.json5"
        bad_file.write_text("{mode: peer}", encoding="utf-8")
        zenoh_config(ZenohArgs(config_file=str(bad_file)))
    assert "not JSON5 (at line 1, column 8: expected array" in str(file_error.value)
    assert " at /" not in str(file_error.value) and "-->" not in str(file_error.value)
    # a node refuses it before it asks for real-time scheduling or opens anything: exit 2
    assert main(["node", "plant", "--cfg", "transport/unicast/max_links:abc"]) == 2
    err = capsys.readouterr().err
    assert "not JSON5" in err and "scheduling" not in err


def test_a_connect_endpoint_on_port_0_is_refused() -> None:
    with pytest.raises(TransportConfigError, match="--connect='tcp/127.0.0.1:0': must name the port to connect to"):
        zenoh_config(ZenohArgs(connect=["tcp/127.0.0.1:0"]))
    zenoh_config(ZenohArgs(connect=["tcp/127.0.0.1:7447"], listen=["tcp/127.0.0.1:0"]))  # a listener may take any port
