"""Regression tests of the defects a new user found (issue 7), through the real command line."""

from __future__ import annotations

import json
import queue
import signal
import socket
import subprocess
import sys
import threading
import time

import pytest

from tests.conftest import REPO, unique_rig

pytestmark = pytest.mark.process


def cli(*args: str, timeout: float = 90.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "harness.cli", *args], cwd=REPO, capture_output=True, text=True,
                          timeout=timeout)


@pytest.mark.parametrize("args, needles", [
    (["run", "--duration", "inf"], ["duration_s=inf", "finite"]),
    (["sim", "--duration", "inf"], ["duration_s=inf", "finite"]),
    (["run", "--out", "/proc/nope/x"], ["--out", "/proc/nope/x", "directory"]),
    (["theory", "--k1", "inf"], ["k1=inf", "finite"]),
    (["theory", "--lambda", "-1"], ["lambda=-1"]),
    (["theory", "--varsigma", "0"], ["varsigma=0.0"]),
    (["run", "--h", "-1", "--duration", "-2"], ["h_s=-1.0", "duration_s=-2.0"]),  # every problem, not the first
])
def test_bad_values_are_configuration_errors_before_anything_starts(tmp_path, args, needles) -> None:
    out = tmp_path / "out"
    full = [*args, "--out", str(out)] if args[0] == "run" and "--out" not in args else list(args)
    res = cli(*full)
    assert res.returncode == 2, res.stderr
    assert "configuration error" in res.stderr and "Traceback" not in res.stderr
    assert "RuntimeWarning" not in res.stderr
    for n in needles:
        assert n in res.stderr, res.stderr
    assert not (out / "summary.json").exists() and not (out / "plant.log").exists()


def test_out_naming_a_file_is_a_configuration_error(tmp_path) -> None:
    f = tmp_path / "a-file"
    f.write_text("x")
    res = cli("run", "--out", str(f))
    assert res.returncode == 2 and str(f) in res.stderr and "existing file" in res.stderr


def test_a_busy_listen_port_names_the_endpoint_without_rust_paths(tmp_path) -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen(1)
        ep = f"tcp/127.0.0.1:{s.getsockname()[1]}"
        res = cli("run", "--listen", ep, "--out", str(tmp_path / "o"), "--duration", "1", "--no-theory")
    assert res.returncode == 2, res.stderr
    assert ep in res.stderr and ".rs" not in res.stderr and " at /" not in res.stderr


def test_help_is_for_users() -> None:
    for cmd in (["run"], ["sim"], ["theory"], ["bench"], ["node"]):
        res = cli(*cmd, "--help")
        assert res.returncode == 0
        text = res.stdout
        assert "issue" not in text and "``" not in text and "harness/cli" not in text, text
    run_help = " ".join(cli("run", "--help").stdout.split())
    assert "(default: 3.0)" in run_help  # defaults are shown
    assert "--json" in cli("theory", "--help").stdout and "print JSON" in cli("bench", "--help").stdout
    node_help = cli("node", "--help").stdout
    from harness.nodes.registry import NODE_CLASSES, available_roles

    roles_line = " ".join(node_help.split("which node:")[1].split())
    assert roles_line.startswith(", ".join(map(str, available_roles())))
    assert not any(str(r) in roles_line.split(" --")[0] for r, cls in NODE_CLASSES.items() if cls is None)


def test_a_standalone_node_says_what_it_waits_for(tmp_path) -> None:
    from harness.transport.zenoh_backend import free_tcp_endpoint

    rig = unique_rig()
    proc = subprocess.Popen([sys.executable, "-m", "harness.nodes", "plant", "--rig", rig, "--listen", free_tcp_endpoint()],
                            cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    lines: queue.Queue[str] = queue.Queue()
    threading.Thread(target=lambda: [lines.put(ln) for ln in proc.stdout], daemon=True).start()  # type: ignore[union-attr]
    seen = []
    try:
        deadline = time.monotonic() + 60
        while not any("waiting for start" in ln for ln in seen):
            assert time.monotonic() < deadline, "".join(seen)
            try:
                seen.append(lines.get(timeout=1.0))
            except queue.Empty:
                assert proc.poll() is None, "".join(seen)
        text = "".join(seen)
        assert "no --scenario given" in text and "default scenario" in text
        assert f"hil/{rig}/events" in text and "start timeout 600 s" in text and "listen=tcp/127.0.0.1:" in text
    finally:
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(30) == 0


def test_ctrl_c_before_start_stops_at_once_saying_so(tmp_path) -> None:
    out = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "-m", "harness.cli", "run", "--external", "plant", "--out", str(out),
                             "--rig", unique_rig(), "--no-theory"], cwd=REPO, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    lines: queue.Queue[str] = queue.Queue()
    threading.Thread(target=lambda: [lines.put(ln) for ln in proc.stderr], daemon=True).start()  # type: ignore[union-attr]
    seen: list[str] = []
    deadline = time.monotonic() + 60
    while not any("waiting for external node(s): plant" in ln for ln in seen):
        assert time.monotonic() < deadline and proc.poll() is None, "".join(seen)
        try:
            seen.append(lines.get(timeout=1.0))
        except queue.Empty:
            pass
    proc.send_signal(signal.SIGINT)
    code = proc.wait(60)
    rest = []
    while True:
        try:
            rest.append(lines.get(timeout=2.0))
        except queue.Empty:
            break
    assert code == 1
    assert any("stopping: SIGINT before start" in ln for ln in rest), "".join(seen + rest)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["verdict"] == "fail" and "interrupted by SIGINT" in summary["reasons"]


def test_a_long_sampling_interval_runs_and_is_never_a_hung_controller(tmp_path) -> None:
    out = tmp_path / "run"
    res = cli("run", "--h", "1", "--duration", "5", "--out", str(out), "--no-theory", "--quiet", timeout=180)
    summary = json.loads((out / "summary.json").read_text())
    assert not any("hung" in r for r in summary["reasons"]), summary["reasons"]
    # one command per h over the run window (a diverging run stops early; the last h may not fit)
    assert summary["commands_applied"] >= max(2, int(summary["duration_s"] / 1.0) - 1) and res.returncode in (0, 1)
    assert all(p["exit_code"] == 0 for p in summary["processes"].values())
