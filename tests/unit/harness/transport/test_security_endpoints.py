"""The endpoint and host checks of the bundle command (pure: harness.transport.security)."""

from __future__ import annotations

import pytest

from controller.errors import ConfigError
from harness.transport.security import Endpoint, check_endpoint, check_host, listening_nodes, parse_endpoint
from harness.wire.plan import standard_plan


@pytest.mark.parametrize("text, want", [
    ("tcp/10.0.0.7:7450", Endpoint("tcp", "10.0.0.7", 7450)),
    ("tls/plant.lab:0", Endpoint("tls", "plant.lab", 0)),
    ("tcp/[fd00::7]:7450", Endpoint("tcp", "fd00::7", 7450)),
    ("tcp/127.0.0.1:1#exit_on_failure=false;retry_period_init_ms=100", Endpoint("tcp", "127.0.0.1", 1)),
    ("tcp/10.0.0.7:7450?iface=eth0", Endpoint("tcp", "10.0.0.7", 7450)),
])
def test_endpoints_are_split_into_protocol_host_and_port(text: str, want: Endpoint) -> None:
    assert parse_endpoint("--listen", text) == want


@pytest.mark.parametrize("text, rule", [
    ("garbage", "must be PROTO/HOST:PORT"),
    ("tcp/10.0.0.7", "must be PROTO/HOST:PORT"),
    ("tcp/10.0.0.7:port", "must be PROTO/HOST:PORT"),
    ("/10.0.0.7:1", "must be PROTO/HOST:PORT"),
    ("tcp/10.0.0.7:70000", "the port must be 0..65535"),
    ("tcp/::1:7447", "an IPv6 host goes in brackets"),
    ("tcp/[not-v6]:7447", "is not an IPv6 address"),
    ("tcp/not a host!:7447", "its host must be an IP address or a DNS name"),
    ("tcp/:7447", "its host must be an IP address or a DNS name"),
])
def test_malformed_endpoints_are_named_with_the_rule(text: str, rule: str) -> None:
    with pytest.raises(ConfigError, match=rule) as e:
        parse_endpoint("--listen", text)
    assert e.value.name == "--listen" and e.value.value == text


def test_an_endpoint_must_fit_the_mode_and_be_connectable_where_others_connect() -> None:
    assert check_endpoint("--listen", "tls/10.0.0.7:0", "tls", connected_to=False).port == 0
    with pytest.raises(ConfigError, match="must use the tls/ protocol in tls mode"):
        check_endpoint("--listen", "tcp/10.0.0.7:7450", "tls", connected_to=False)
    with pytest.raises(ConfigError, match="must use the tcp/ protocol in acl mode"):
        check_endpoint("--listen", "tls/10.0.0.7:7450", "acl", connected_to=True)
    with pytest.raises(ConfigError, match=r"must name a port \(1..65535\)"):
        check_endpoint("--listen", "tcp/10.0.0.7:0", "acl", connected_to=True)
    with pytest.raises(ConfigError, match="not 0.0.0.0 or ::"):
        check_endpoint("--listen", "tcp/0.0.0.0:7450", "acl", connected_to=True)
    with pytest.raises(ConfigError, match="not 0.0.0.0 or ::"):
        check_endpoint("--router", "tcp/[::]:7447", "acl", connected_to=True)


def test_loopback_endpoints_are_recognised() -> None:
    assert parse_endpoint("e", "tcp/127.0.0.1:1").loopback and parse_endpoint("e", "tcp/[::1]:1").loopback
    assert parse_endpoint("e", "tls/localhost:1").loopback
    assert not parse_endpoint("e", "tcp/10.0.0.2:7447").loopback and not parse_endpoint("e", "tcp/lab:1").loopback


@pytest.mark.parametrize("host", ["10.0.0.7", "fd00::7", "localhost", "plant.lab", "a-b.c1.example"])
def test_hosts_are_ip_addresses_or_dns_names(host: str) -> None:
    assert check_host("--host", host) == host


@pytest.mark.parametrize("host", ["", "not a host!", "-plant", "plant-", "a..b", "under_score", "x" * 64, "é.lab"])
def test_other_hosts_are_refused_naming_the_value(host: str) -> None:
    with pytest.raises(ConfigError, match="must be an IP address or a DNS name") as e:
        check_host("--host", host)
    assert e.value.value == host


def test_who_listens_depends_on_the_mode() -> None:
    plan = standard_plan("r", record=True)
    assert listening_nodes(plan, "acl") == ["plant", "recorder"]  # the controller accepts no direct link
    assert listening_nodes(plan, "tls") == ["plant", "controller", "recorder"]
    assert listening_nodes(plan, "off") == []
