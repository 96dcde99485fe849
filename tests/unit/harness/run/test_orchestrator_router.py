"""The orchestrator's own session (the run's Zenoh router) opens with the scenario's ``transport.zenoh_cfg``."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import zenoh

import harness.transport.zenoh_backend as zb
from harness.run.orchestrator import Orchestrator, RunOptions
from harness.scenario import Scenario
from tests.conftest import unique_rig


def test_the_router_session_opens_with_the_scenarios_zenoh_cfg(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    opened: list[zenoh.Config] = []  # every config a session of this process opens with
    real = zb.zenoh_config

    def spy(args: zb.ZenohArgs) -> zenoh.Config:
        opened.append(real(args))
        return opened[-1]

    monkeypatch.setattr(zb, "zenoh_config", spy)
    items = ["transport/link/tx/lease:12345", "transport/link/tx/keep_alive:5"]
    sc = Scenario(rig=unique_rig("zcfg"), transport={"zenoh_cfg": items})
    orch = Orchestrator(sc, tmp_path / "run", RunOptions(progress=None, handle_signals=False, theory=False, report=False))
    try:
        orch.configure()
        orch.open()
        assert orch.transport is not None and not orch.transport.closed
        assert orch.transport.args.mode == "router" and orch.transport.args.cfg == items
        conf = opened[-1]
        assert json.loads(conf.get_json("mode")) == "router"
        assert json.loads(conf.get_json("transport/link/tx/lease")) == 12345
        assert json.loads(conf.get_json("transport/link/tx/keep_alive")) == 5
        assert "cfg=" + ";".join(items) in orch.transport.describe()
    finally:
        orch.close()


def test_the_runs_udp_multicast_port_is_held_from_open_to_close(tmp_path: Path) -> None:
    """Two runs of one rig started seconds apart took the same derived port (the first run's nodes bind it
    1–3 s after its plan) and drove each other's plant: the orchestrator now holds the port from open()
    to close(), so a second run planned meanwhile moves past it."""
    from can_bridge.bus import parse_bus_name, udp_port_in_use
    from harness.run.can_plan import udp_port_for

    rig = unique_rig("hold")
    sc = Scenario(rig=rig)
    orch = Orchestrator(sc, tmp_path / "run", RunOptions(progress=None, handle_signals=False, theory=False,
                                                         report=False, can="udp_multicast"))
    assert orch.plan.can is not None
    port = parse_bus_name(orch.plan.can.bus).port
    assert port == udp_port_for(rig) and not udp_port_in_use(port)
    try:
        orch.configure()
        orch.open()
        assert udp_port_in_use(port) and udp_port_for(rig) != port  # a second run of the rig goes elsewhere
    finally:
        orch.close()
    assert not udp_port_in_use(port)
    orch.close()  # idempotent
