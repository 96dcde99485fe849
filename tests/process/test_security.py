"""Whole runs (orchestrator, plant and controller processes) with transport security, attacked by a
rogue session that holds another identity's credentials, read from the run directory.

The rogue (``tests.process.rogue``, its own process) watches the sensors and the commands and puts
well-formed commands that the plant would apply (the next command seq, answering the latest
measurement, 3.21 N·m, marked t_pub_ns = 1) every 5 ms — about twice the controller's rate. The proof that none reached the plant: the plant's
own count of command arrivals (accepted or rejected, its final NodeStats) is at most what the
controller sent (its final NodeStats), and no CommandApplied echoes the rogue's mark. Mode "off" is
the control: there the rogue's commands arrive and are applied. The run itself must pass with the
access control on (under heavy load a stall can trip the plant's watchdog in any mode: rerun).
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import threading
from dataclasses import dataclass
from pathlib import Path

import pytest

from harness.evaluate import RunSummary
from harness.evaluate.data import RunData
from harness.run.orchestrator import Orchestrator, RunOptions, run_hil
from harness.run.processes import ManagedProcess, launcher_argv, stop_processes
from harness.run.security import load_security
from harness.run.security import main as security_main
from harness.scenario import load_scenario
from harness.transport.security import with_scheme
from harness.transport.zenoh_backend import free_tcp_endpoint
from harness.wire import CommandApplied, NodeStats
from harness.wire.plan import standard_plan

from tests.conftest import REPO, unique_rig

pytestmark = pytest.mark.process

RUN_S = 3.0
MARK = 1
"""The rogue's t_pub_ns (tests.process.rogue.MARK): a CommandApplied echoing it is a rogue command applied."""


@dataclass
class Rogue:
    puts: int
    sensors_seen: int


@dataclass
class Attack:
    summary: RunSummary
    rogue: Rogue
    arrivals: int  # commands the plant received (accepted or rejected), its final NodeStats
    sent: int  # commands the controller sent, its final NodeStats
    applied_marked: int  # CommandApplied echoing the rogue's mark


def attacked_run(tmp_path: Path, security: str, identity: str, zmode: str) -> Attack:
    rig = unique_rig("atk")
    out = tmp_path / f"run-{security}-{zmode}"
    router = with_scheme(free_tcp_endpoint(), security)  # type: ignore[arg-type]
    scenario = load_scenario(None, {"rig": rig, "duration_s": RUN_S, "transport.security": security})
    rogue = subprocess.Popen([sys.executable, "-m", "tests.process.rogue", str(out), security, router, rig, identity,
                              zmode], cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    orch = Orchestrator(scenario, out, RunOptions(listen=(router,), theory=False, handle_signals=False, report=False))
    try:
        summary = orch.run()
    finally:
        rogue.send_signal(signal.SIGTERM)
        stdout, _ = rogue.communicate(timeout=30)
    report = json.loads(stdout.strip().splitlines()[-1])
    assert "error" not in report, report
    assert orch.collector is not None
    data = RunData.of(orch.collector)
    final = {m.node: m for m in data.of_type(NodeStats) if m.final}
    assert {"plant", "controller"} <= set(final), "both nodes sent their final NodeStats"
    cmd = "cmd/wheel_torque"
    marked = sum(1 for m in data.of_type(CommandApplied) if m.cmd_t_pub_ns == MARK)
    return Attack(summary, Rogue(report["puts"], report["sensors_seen"]), final["plant"].received.get(cmd, 0),
                  final["controller"].sent.get(cmd, 0), marked)


@pytest.mark.parametrize("security, identity, zmode", [
    ("acl", "plant", "client"),  # the plant's password, as a client of the router (which forwards clients)
    ("tls", "orchestrator", "peer"),  # the orchestrator's certificate; gossip links it to the plant directly
])
def test_a_rogue_with_stolen_credentials_never_reaches_the_plant(tmp_path: Path, security: str, identity: str,
                                                                 zmode: str) -> None:
    a = attacked_run(tmp_path, security, identity, zmode)
    assert a.rogue.sensors_seen > 50 and a.rogue.puts > a.sent  # it was in the network, attacking, all along
    assert a.arrivals <= a.sent and a.applied_marked == 0, (a.arrivals, a.sent, a.applied_marked)
    assert a.summary.verdict == "pass", a.summary.reasons
    assert f"transport security {security}" in a.summary.topology


def test_without_security_the_same_rogue_reaches_the_plant(tmp_path: Path) -> None:
    a = attacked_run(tmp_path, "off", "-", "peer")
    assert a.rogue.puts > a.sent
    assert a.arrivals > a.sent and a.applied_marked > 0, (a.arrivals, a.sent, a.applied_marked)


def test_the_example_scenario_runs(tmp_path: Path) -> None:
    """scenarios/secure.toml (tls + measured clock offset), as docs/security.md shows it."""
    sc = load_scenario(REPO / "scenarios" / "secure.toml", {"rig": unique_rig("ex"), "duration_s": RUN_S})
    s = run_hil(sc, tmp_path / "run", RunOptions(theory=False, handle_signals=False, report=False))
    assert s.verdict == "pass", s.reasons
    assert s.clock_sync is not None and s.clock_sync.used and s.clock_sync.rounds == 8
    assert "transport security tls" in s.topology


@pytest.mark.parametrize("security", ["acl", "tls"])
def test_a_bundle_serves_an_external_node_started_by_hand(tmp_path: Path, security: str) -> None:
    """The multi-host flow on one machine: `tarc-hil security` writes the bundle, the orchestrator
    runs with transport.security_dir and --external plant, the plant is started by hand with the
    command line the bundle command printed (its own --zenoh-config)."""
    rig = unique_rig("bdl")
    bundle = tmp_path / "bundle"
    router = with_scheme(free_tcp_endpoint(), security)  # type: ignore[arg-type]
    assert security_main(["--rig", rig, "--out", str(bundle), "--mode", security, "--router", router]) == 0
    scenario_file = tmp_path / "scenario.toml"
    scenario_file.write_text(f'rig = "{rig}"\nduration_s = {RUN_S}\n[transport]\nsecurity = "{security}"\n'
                             f'security_dir = "{bundle}"\nclock_offset_ns = "auto"\n')
    scenario = load_scenario(scenario_file)
    files = load_security(bundle, standard_plan(rig), security)
    result: dict[str, object] = {}

    def orchestrate() -> None:
        try:
            result["summary"] = run_hil(scenario, tmp_path / "run", RunOptions(
                external=("plant",), listen=(router,), theory=False, handle_signals=False, report=False))
        except BaseException as exc:  # noqa: BLE001 - reported below
            result["error"] = exc

    orch = threading.Thread(target=orchestrate)
    orch.start()
    plant = ManagedProcess("plant", launcher_argv("harness.nodes", [
        "plant", "--scenario", str(scenario_file), *files.node_args("plant"), "--connect", router]),
        tmp_path / "plant.log", cwd=REPO).start()
    try:
        orch.join(timeout=120)
        assert not orch.is_alive(), "the run did not end"
    finally:
        stop_processes([plant], 5.0)
    assert "error" not in result, result.get("error")
    s = result["summary"]
    assert s.verdict == "pass", (s.reasons, (tmp_path / "plant.log").read_text()[-2000:])  # type: ignore[attr-defined]
    assert s.clock_sync is not None and s.clock_sync.used  # type: ignore[attr-defined]
