"""`tarc-hil run` end to end with real OS processes and real Zenoh sessions (issue 4).

No wall-clock assertions: every wait is on a condition (a line on the orchestrator's stderr, a file,
a process exit) with a generous timeout. Runs use a unique rig and a fresh out dir each, so they
may run concurrently with anything else on the machine.
"""

from __future__ import annotations

import json
import os
import queue
import shutil
import signal
import subprocess
import sys
import textwrap
import threading
import time
import uuid
from pathlib import Path

import pytest

from harness.evaluate import RunSummary
from harness.run.processes import ManagedProcess, launcher_argv, pids_alive, stop_processes

from tests.conftest import REPO, wait_for
RUN_TIMEOUT_S = 120.0


def run_processes(marker: str) -> list[int]:
    """Live processes whose command line contains ``marker`` (the run's out dir): a /proc scan."""
    found = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit() or int(d.name) == os.getpid():
            continue
        try:
            cmd = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except OSError:
            continue
        if marker in cmd:
            found.append(int(d.name))
    return pids_alive(found)


def kill_run(marker: str) -> list[int]:
    """SIGKILL every live process whose command line contains ``marker``; their pids (never leave anything
    behind, even on failure)."""
    left = run_processes(marker)
    for pid in left:
        os.kill(pid, signal.SIGKILL)
    return left


class Orch:
    """``python -m harness.cli run …`` as a subprocess, its stderr lines in a queue."""

    def __init__(self, tmp: Path, *args: str, rig: str | None = None, duration_s: float = 6.0,
                 report: bool = False) -> None:
        self.rig = rig or f"t{uuid.uuid4().hex[:10]}"
        self.out = tmp / f"run-{self.rig}"
        # the plots and HTML only where a test reads them (the summary comes from the recording all the same)
        argv = [sys.executable, "-m", "harness.cli", "run", "--duration", str(duration_s), "--rig", self.rig,
                "--out", str(self.out), *args, *(() if report else ("--no-report",))]
        self.proc = subprocess.Popen(argv, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                     env={**os.environ, "PYTHONUNBUFFERED": "1"})
        self.lines: queue.Queue[str] = queue.Queue()
        self.stderr: list[str] = []
        self.stdout = ""
        self._t_err = threading.Thread(target=self._read_err, daemon=True)
        self._t_err.start()
        self._t_out = threading.Thread(target=self._read_out, daemon=True)
        self._t_out.start()

    def _read_err(self) -> None:
        assert self.proc.stderr is not None
        for line in self.proc.stderr:
            self.stderr.append(line)
            self.lines.put(line)

    def _read_out(self) -> None:
        assert self.proc.stdout is not None
        self.stdout = self.proc.stdout.read()

    def wait_line(self, needle: str, timeout_s: float = 60.0) -> str:
        deadline = time.monotonic() + timeout_s
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                raise AssertionError(f"no stderr line containing {needle!r}; got:\n{''.join(self.stderr)}")
            try:
                line = self.lines.get(timeout=min(left, 0.5))
            except queue.Empty:
                if self.proc.poll() is not None and self.lines.empty():
                    raise AssertionError(f"orchestrator exited ({self.proc.returncode}) before {needle!r}:\n"
                                         f"{''.join(self.stderr)}") from None
                continue
            if needle in line:
                return line

    def node_pids(self) -> dict[str, int]:
        pids = {}
        for line in self.stderr:
            if line.startswith("node ") and ": pid " in line:
                name, rest = line[len("node "):].split(": pid ", 1)
                pids[name] = int(rest.split()[0])
        return pids

    def finish(self, timeout_s: float = RUN_TIMEOUT_S) -> int:
        try:
            code = self.proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            raise
        self._t_err.join(timeout=10)
        self._t_out.join(timeout=10)
        return code

    def summary(self) -> RunSummary:
        return RunSummary.model_validate(json.loads((self.out / "summary.json").read_text()))

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(timeout=30)

    def kill_all(self) -> list[int]:
        """Kill the orchestrator if it still runs, then every process of its run still alive; their pids."""
        self.kill()
        return kill_run(str(self.out))


def assert_no_orphans(o: Orch, pids: dict[str, int]) -> None:
    assert pids_alive(pids.values()) == [], f"node processes still alive: {pids}"
    assert run_processes(str(o.out)) == []


# ------------------------------------------------------------------------------ full runs
@pytest.mark.process
def test_default_run_passes_with_separate_processes(default_run):
    o, code = default_run.orch, default_run.code
    assert code == 0, "".join(o.stderr) + o.stdout
    s = o.summary()
    assert s.verdict == "pass" and s.reasons == []
    pids = {name: p.pid for name, p in s.processes.items()}
    assert set(pids) == {"plant", "bridge", "controller", "recorder"}  # the default run goes over CAN (issue 10)
    assert len(set(pids.values()) | {o.proc.pid}) == 5, pids  # plant, bridge, controller, recorder, orchestrator
    assert all(p.exit_code == 0 for p in s.processes.values()), s.processes
    assert s.commands_applied > 0 and s.loop_latency_s is not None and s.effective_delay_s is not None
    assert s.messages["cmd/wheel_torque"].sent > 0 and s.messages["sensors/wheels"].received > 0
    assert all(c.lost is not None and c.lost >= 0 for t, c in s.messages.items() if t != "can/frames")
    assert s.rms_tracking_error_rad is not None and s.max_cross_track_m is not None
    assert s.scenario["rig"] == o.rig and s.scenario["duration_s"] == 6.0
    assert "verdict: PASS" in o.stdout
    # the recording and the report built from it (issue 11)
    assert s.artifacts["mcap"] == str((o.out / "run.mcap").resolve())
    assert s.artifacts["report"] == str((o.out / "report" / "report.html").resolve()) and Path(s.artifacts["report"]).is_file()
    # summary.json gains events, rejections and host (issue 7)
    kinds = {(e.node, e.kind) for e in s.events}
    assert {("orchestrator", "start"), ("plant", "ready"), ("controller", "t0"), ("plant", "stopping")} <= kinds
    assert s.host is not None and s.host.cpus and s.host.load_average_start and s.host.load_average_end
    assert s.host.packages.get("eclipse-zenoh") not in (None, "not installed")
    assert isinstance(s.rejections, dict)
    # every timing default was written out: a reader sees what the run used
    assert s.scenario["transport"]["watchdog_s"] == 0.1 and s.scenario["controller"]["estimator"]["window_s"] > 0
    # the nodes log their lifecycle (issue 7: the logs were empty)
    for node in ("plant", "bridge", "controller"):
        log = (o.out / f"{node}.log").read_text()
        assert "ready" in log and "start: t0_ns=" in log and "stopped:" in log, log
    # the nodes of the loop report the scheduling they got, or why not (issue 12); the recorder asks for none
    for node in ("plant", "bridge", "controller"):
        got = s.processes[node].scheduling
        assert got is not None and got.requested_priority == 50, s.processes
        assert (got.policy, got.priority, got.reason) == ("SCHED_FIFO", 50, None) or got.reason, got
        assert f"{node} scheduling: {got.policy} priority {got.priority}" in (o.out / f"{node}.log").read_text()
    assert s.processes["recorder"].scheduling is None
    assert default_run.left_alive == []  # read just after the orchestrator exited
    assert_no_orphans(o, pids)


@pytest.mark.process
@pytest.mark.parametrize("victim", ["plant", "bridge", "controller"])
def test_sigkill_of_a_node_fails_the_run_naming_it(tmp_path, orchs, victim):
    o = Orch(tmp_path, duration_s=60.0)
    orchs.append(o)
    o.wait_line("start: run for")
    pids = o.node_pids()
    assert set(pids) == {"plant", "bridge", "controller", "recorder"}
    os.kill(pids[victim], signal.SIGKILL)
    code = o.finish()
    assert code == 1, "".join(o.stderr)
    s = o.summary()
    assert s.verdict == "fail"
    assert any(r.startswith(f"node {victim}") and "SIGKILL" in r for r in s.reasons), s.reasons
    assert s.processes[victim].exit_code == -signal.SIGKILL
    # the dead node's counts are true or unknown, never received > sent (issue 7)
    for stream, c in s.messages.items():
        assert c.received is None or c.sent is None or c.received + (c.rejected or 0) <= c.sent, (stream, c)
        assert c.sent is not None or victim in (c.note or "") or stream == "can/frames", (stream, c)  # unknown: the dead node
    assert any(c.note and victim in c.note for c in s.messages.values()), s.messages
    assert_no_orphans(o, pids)


@pytest.mark.process
def test_hung_node_is_detected_by_its_heartbeat(tmp_path, orchs):
    o = Orch(tmp_path, duration_s=60.0)
    orchs.append(o)
    o.wait_line("start: run for")
    pids = o.node_pids()
    os.kill(pids["controller"], signal.SIGSTOP)
    try:
        code = o.finish()
    finally:
        if pids_alive([pids["controller"]]):
            os.kill(pids["controller"], signal.SIGCONT)
    assert code == 1
    s = o.summary()
    assert any(r.startswith("node controller hung") for r in s.reasons), s.reasons
    assert_no_orphans(o, pids)


@pytest.mark.process
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_sigint_or_sigterm_to_the_orchestrator_stops_cleanly(tmp_path, orchs, sig):
    o = Orch(tmp_path, duration_s=60.0)
    orchs.append(o)
    o.wait_line("start: run for")
    pids = o.node_pids()
    o.proc.send_signal(sig)
    code = o.finish()
    assert code == 1, "".join(o.stderr)  # documented: interrupted = verdict fail, exit 1, summary written
    s = o.summary()
    assert s.verdict == "fail" and f"interrupted by {sig.name}" in s.reasons
    assert all(p.exit_code is not None for p in s.processes.values())
    assert_no_orphans(o, pids)


@pytest.mark.process
def test_a_run_directory_removed_mid_run_is_an_error_naming_summary_json_not_a_traceback(tmp_path, orchs):
    o = Orch(tmp_path, "--can", "none", duration_s=6.0)
    orchs.append(o)
    o.wait_line("start: run for")
    pids = o.node_pids()
    shutil.rmtree(o.out)
    code = o.finish()
    err = "".join(o.stderr)
    assert code == 1, err
    assert "Traceback" not in err, err
    assert f"{o.out / 'summary.json'}: cannot write the run's summary" in err and "verdict fail" in err, err
    assert_no_orphans(o, pids)


@pytest.mark.process
def test_two_concurrent_runs_with_different_rigs_both_pass(tmp_path, orchs):
    # rig isolation, so a law and h with a wide margin: two runs on two cores see loop latency p99 ~15 ms, where
    # TARC at h = 10 ms can leave its region (one such run failed its UUB rule in CI) and TDC at h = 20 ms
    # stays inside (tarc-hil theory --sampled --controller tdc --h 0.02 --latency-ms 10: [11.75, 56.18] ms).
    # Direct wiring, normal scheduling: two runs' six SCHED_FIFO loop processes on two cores stall each other
    # (FIFO at one priority does not time-slice: plant stalls of ~130 ms were seen). At normal scheduling, eight
    # busy processes on two cores held a plant's commands back 107 ms once (CI: its receive thread not run; the
    # controller sent on time): the plant watchdog gets 0.3 s here, since this test is about rig isolation
    args = ("--controller", "tdc", "--h", "0.02", "--can", "none", "--set", "transport.realtime_priority=0",
            "--set", "transport.watchdog_s=0.3")
    a = Orch(tmp_path, *args, duration_s=6.0)
    b = Orch(tmp_path, *args, duration_s=6.0)
    orchs.extend([a, b])
    codes = [a.finish(), b.finish()]
    assert codes == [0, 0], "".join(a.stderr) + "".join(b.stderr)
    sa, sb = a.summary(), b.summary()
    assert sa.rig != sb.rig and sa.verdict == sb.verdict == "pass"
    assert set(p.pid for p in sa.processes.values()).isdisjoint(p.pid for p in sb.processes.values())


@pytest.mark.process
def test_zenoh_settings_of_the_scenario_reach_every_nodes_session_of_a_run_that_passes(tmp_path, orchs):
    items = ["transport/link/tx/lease:12000", "transport/link/tx/keep_alive:3"]  # harmless: a longer lease
    o = Orch(tmp_path, "--set", "transport.zenoh_cfg=" + json.dumps(items), duration_s=4.0)
    orchs.append(o)
    assert o.finish() == 0, "".join(o.stderr) + o.stdout
    s = o.summary()
    assert s.verdict == "pass" and s.scenario["transport"]["zenoh_cfg"] == items
    for node in ("plant", "bridge", "controller", "recorder"):  # each node's session, as its ready line describes it
        assert "cfg=" + ";".join(items) in (o.out / f"{node}.log").read_text(), node


class _NeverDoneTheory:
    """Stands in for the theory job: never finishes; ``on_wait`` runs when the run starts waiting (once)."""

    def __init__(self, on_wait=None) -> None:
        self.on_wait = on_wait
        self.result = None
        self.reason = None
        self.proc = type("P", (), {"pid": 0})()

    @property
    def done(self) -> bool:
        return False

    def describe(self) -> str:
        return "theory: a stand-in that never finishes"

    def wait(self, timeout_s, interrupted, period_s=0.02) -> None:
        if self.on_wait is not None:
            f, self.on_wait = self.on_wait, None
            f()
        deadline = time.monotonic() + timeout_s
        while not interrupted() and time.monotonic() < deadline:
            time.sleep(period_s)
        self.reason = ("the run was interrupted before the theory computation finished" if interrupted()
                       else "theory computation did not finish")

    def cancel(self) -> None:
        pass


@pytest.mark.process
@pytest.mark.parametrize("when", ["stop", "theory_wait"])
def test_a_signal_after_the_run_window_still_interrupts(tmp_path, monkeypatch, when):
    """A SIGTERM during the stop phase or while waiting for the theory (i.e. after the run window,
    before summary.json is written) must give verdict fail / "interrupted by SIGTERM" and must not
    wait out the theory timeout (the run would then pass)."""
    import harness.run.orchestrator as orch
    from harness.scenario import Scenario

    if threading.current_thread() is not threading.main_thread():
        pytest.skip("signal handlers need the main thread")
    send = lambda: os.kill(os.getpid(), signal.SIGTERM)  # caught by run_hil's handler
    fake = _NeverDoneTheory(on_wait=send if when == "theory_wait" else None)
    monkeypatch.setattr(orch, "TheoryJob", lambda *a, **k: fake)
    if when == "stop":
        real_stop_nodes = orch.Orchestrator.stop_nodes

        def stop_nodes_then_signal(self):
            real_stop_nodes(self)
            send()
            time.sleep(0.05)  # let the handler run (it runs between bytecodes of the main thread)

        monkeypatch.setattr(orch.Orchestrator, "stop_nodes", stop_nodes_then_signal)
    rig = f"t{uuid.uuid4().hex[:10]}"
    summary = orch.run_hil(Scenario(rig=rig, duration_s=2.0), tmp_path / "run",
                           orch.RunOptions(handle_signals=True, theory_wait_s=RUN_TIMEOUT_S * 10))
    assert summary.verdict == "fail" and "interrupted by SIGTERM" in summary.reasons, summary.reasons
    assert summary.theory_reason is not None and "interrupted" in summary.theory_reason
    on_disk = RunSummary.model_validate(json.loads((tmp_path / "run" / "summary.json").read_text()))
    assert on_disk.verdict == "fail" and "interrupted by SIGTERM" in on_disk.reasons
    assert all(p.exit_code is not None for p in summary.processes.values())
    assert run_processes(str(tmp_path / "run")) == []


# ------------------------------------------------------------------------------ configuration errors
@pytest.mark.process
@pytest.mark.parametrize("args, needles", [
    (["--h", "-0.5"], ["h_s", "-0.5"]),
    (["--set", "verdict.max_cross_track_m=-1"], ["verdict.max_cross_track_m", "-1"]),
    (["--can", "vcan0"], ["--can", "vcan0"]),
    (["--can", "none", "--external", "bridge"], ["--external", "bridge"]),
    (["--can", "virtual"], ["--can", "virtual", "lockstep"]),
    (["--no-emulator"], ["--no-emulator", "socketcan:can0"]),
    (["--can-log", "frames.txt"], ["--can-log", ".log"]),
    (["--plant", "arm2", "--can", "udp_multicast"], ["--can", "32.767"]),
    (["--set", 'transport.zenoh_cfg=["transport/unicast/no_such_key:1"]'], ["transport.zenoh_cfg", "no_such_key"]),
    (["--set", 'transport.zenoh_cfg=["mode:\\"client\\""]'], ["transport.zenoh_cfg", "transport.mode"]),
    # accepted item by item, refused together (lowlatency needs qos off): named when the router opens
    (["--set", 'transport.zenoh_cfg=["transport/unicast/lowlatency:true"]'], ["transport.zenoh_cfg", "lowlatency"]),
])
def test_invalid_configuration_exits_2_naming_the_value(tmp_path, args, needles):
    res = subprocess.run([sys.executable, "-m", "harness.cli", "run", "--out", str(tmp_path / "x"), *args],
                         cwd=REPO, capture_output=True, text=True, timeout=60)
    assert res.returncode == 2, res.stderr
    assert "configuration error" in res.stderr
    for n in needles:
        assert n in res.stderr
    assert not (tmp_path / "x" / "summary.json").exists()


@pytest.mark.process
@pytest.mark.parametrize("role", ["bogus"])
def test_node_not_available_yet_exits_2(role):  # every role has its node now: an unknown one is refused alike
    res = subprocess.run([sys.executable, "-m", "harness.cli", "node", role, "--scenario", "x.toml"],
                         cwd=REPO, capture_output=True, text=True, timeout=60)
    assert res.returncode == 2
    assert "must be one of" in res.stderr and role in res.stderr


# ------------------------------------------------------------------------------ process management (dummy children)
def _script(tmp: Path, name: str, body: str) -> Path:
    p = tmp / f"{name}.py"
    p.write_text(textwrap.dedent(body))
    return p


@pytest.mark.process
def test_stop_escalates_to_sigkill_when_sigterm_is_ignored(tmp_path):
    ready = tmp_path / "ready"
    script = _script(tmp_path, "stubborn", f"""
        import signal, time, pathlib
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        pathlib.Path({str(ready)!r}).write_text("x")
        time.sleep(120)
    """)
    p = ManagedProcess("stubborn", [sys.executable, str(script)], tmp_path / "stubborn.log").start()
    wait_for(ready.exists, 30, "the child to ignore SIGTERM")
    stop_processes([p], grace_s=0.3)
    assert p.exit_code() == -signal.SIGKILL
    assert pids_alive([p.pid]) == []


@pytest.mark.process
def test_clean_child_exits_on_sigterm_and_group_is_killed(tmp_path):
    gpid_file = tmp_path / "gpid"
    script = _script(tmp_path, "parent", f"""
        import pathlib, subprocess, sys, time
        g = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(120)"])
        pathlib.Path({str(gpid_file)!r}).write_text(str(g.pid))
        time.sleep(120)
    """)
    p = ManagedProcess("parent", [sys.executable, str(script)], tmp_path / "parent.log").start()
    assert os.getpgid(p.pid) == p.pid != os.getpgid(0)  # its own process group
    gpid = int(wait_for(lambda: gpid_file.exists() and gpid_file.read_text(), 30, "the grandchild pid"))
    assert os.getpgid(gpid) == p.pid
    stop_processes([p], grace_s=5.0)
    assert p.exit_code() == -signal.SIGTERM
    wait_for(lambda: pids_alive([gpid]) == [], 10, "the grandchild to die with its group")


@pytest.mark.process
def test_children_die_with_the_orchestrator_pdeathsig(tmp_path):
    ready = tmp_path / "sleeper-ready"
    (tmp_path / "sleeper.py").write_text(f"import pathlib, time\npathlib.Path({str(ready)!r}).write_text('x')\n"
                                         "time.sleep(120)\n")
    cpid_file = tmp_path / "cpid"
    script = _script(tmp_path, "orch", f"""
        import pathlib, sys, time
        sys.path.insert(0, {str(REPO)!r})
        from harness.run.processes import ManagedProcess, launcher_argv
        p = ManagedProcess("sleeper", launcher_argv("sleeper", [])).start()
        pathlib.Path({str(cpid_file)!r}).write_text(str(p.pid))
        time.sleep(120)
    """)
    env = {**os.environ, "PYTHONPATH": f"{tmp_path}{os.pathsep}{REPO}"}
    orch = subprocess.Popen([sys.executable, str(script)], env=env)
    try:
        cpid = int(wait_for(lambda: cpid_file.exists() and cpid_file.read_text(), 30, "the child pid"))
        wait_for(ready.exists, 30, "the child to run its module (past the launcher's prctl)")
        assert os.getpgid(cpid) == cpid  # own process group: only PR_SET_PDEATHSIG can take it down
        orch.kill()
        orch.wait(timeout=10)
        wait_for(lambda: pids_alive([cpid]) == [], 10, "PR_SET_PDEATHSIG to kill the orphan")
    finally:
        if orch.poll() is None:
            orch.kill()


@pytest.mark.process
def test_launcher_runs_module_with_args(tmp_path):
    (tmp_path / "echoargs.py").write_text("import sys, pathlib\npathlib.Path(sys.argv[1]).write_text(' '.join(sys.argv))\n")
    out = tmp_path / "args.txt"
    env = {**os.environ, "PYTHONPATH": f"{tmp_path}{os.pathsep}{REPO}"}
    p = ManagedProcess("echo", launcher_argv("echoargs", [str(out), "--x", "1"]), env=env).start()
    wait_for(lambda: p.exit_code() is not None, 30, "the launcher to exit")
    assert p.reap() == 0
    assert out.read_text().endswith(f"{out} --x 1")
