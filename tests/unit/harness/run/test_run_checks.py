"""What a run refuses before it starts anything: a directory holding an earlier run, a --listen
endpoint on port 0, a link trace file that cannot be read (exit 2, nothing written or started)."""

from __future__ import annotations

from pathlib import Path

import pytest

from controller.errors import ConfigError
from harness.cli.main import main
from harness.run.links import check_trace_files
from harness.run.orchestrator import RUN_FILES, RunOptions, prepare_out_dir
from harness.scenario import Scenario


@pytest.mark.parametrize("name", RUN_FILES)
def test_a_run_never_writes_into_the_directory_of_an_earlier_one(tmp_path: Path, name: str,
                                                                  capsys: pytest.CaptureFixture[str]) -> None:
    old = tmp_path / "old"
    old.mkdir()
    (old / name).write_text("the earlier run's", encoding="utf-8")
    with pytest.raises(ConfigError, match=f"must not hold an earlier run \\(it has {name}\\)"):
        prepare_out_dir(old, fresh=True)
    assert prepare_out_dir(old) == old  # a directory that is not a run's (a sweep's, a report's): as before
    assert main(["run", "--duration", "1", "--can", "none", "--no-theory", "--quiet", "--out", str(old)]) == 2
    assert "must not hold an earlier run" in capsys.readouterr().err
    assert sorted(p.name for p in old.iterdir()) == [name]  # nothing written beside it
    assert (old / name).read_text(encoding="utf-8") == "the earlier run's"
    empty = tmp_path / "empty"
    empty.mkdir()
    for other in ("notes.txt", "plan.json", "scenario.toml"):  # what an attempt refused at exit 2 may leave
        (empty / other).write_text("mine", encoding="utf-8")
    assert prepare_out_dir(empty, fresh=True) == empty  # other files do not make it a run's


def test_an_empty_out_is_refused_not_taken_for_the_default(monkeypatch: pytest.MonkeyPatch,
                                                           capsys: pytest.CaptureFixture[str]) -> None:
    """`tarc-hil run --out ""` (an unset "$OUT") ran into runs/<stamp>-<rig> as if --out were not given;
    report and recover refuse an empty --out."""
    from harness.run import orchestrator

    def started(*_a: object, **_k: object) -> None:
        raise AssertionError("the run started")

    monkeypatch.setattr(orchestrator, "run_hil", started)
    assert main(["run", "--duration", "1", "--can", "none", "--no-theory", "--quiet", "--out", ""]) == 2
    assert "--out='': must name a directory (it is empty" in capsys.readouterr().err


def _prepare_many(path: str, times: int) -> None:
    for _ in range(times):
        prepare_out_dir(Path(path))


def test_the_nodes_of_a_run_checking_their_run_dir_at_once_all_pass(tmp_path: Path) -> None:
    """Every node of a run checks its --run-dir as it starts, at the same moment: each check writes a
    probe of its own (one shared probe name let one process remove it under another: ENOENT, the node
    died with exit 2 — seen in the transport bench's runs)."""
    import multiprocessing

    (tmp_path / ".write-test").write_text("mine", encoding="utf-8")  # a file of that name is no probe
    ctx = multiprocessing.get_context("fork")
    procs = [ctx.Process(target=_prepare_many, args=(str(tmp_path), 300)) for _ in range(4)]
    for p in procs:
        p.start()
    for p in procs:
        p.join(timeout=120)
    assert [p.exitcode for p in procs] == [0, 0, 0, 0]
    assert sorted(q.name for q in tmp_path.iterdir()) == [".write-test"]  # no probe left behind
    assert (tmp_path / ".write-test").read_text(encoding="utf-8") == "mine"


def test_an_attempt_refused_late_leaves_no_earlier_run_behind(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """A run refused by a check after configure wrote plan.json and scenario.toml (a security bundle that is
    not there): the next attempt into the same --out reports its own problem again, not an earlier run."""
    out = tmp_path / "out"
    argv = ["run", "--duration", "1", "--can", "none", "--no-theory", "--quiet", "--out", str(out),
            "--set", "transport.security=acl", "--set", f"transport.security_dir={tmp_path / 'no-bundle'}"]
    for _ in range(2):
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert "security_dir" in err and "earlier run" not in err, err


def test_the_scenario_file_a_run_would_overwrite_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    exp = tmp_path / "exp1"
    exp.mkdir()
    mine = exp / "scenario.toml"
    mine.write_text("duration_s = 1.0\n", encoding="utf-8")
    assert main(["run", "--scenario", str(mine), "--can", "none", "--out", str(exp)]) == 2
    assert "the run writes its resolved scenario there" in capsys.readouterr().err
    assert mine.read_text(encoding="utf-8") == "duration_s = 1.0\n"


@pytest.mark.parametrize("ep", ["tcp/127.0.0.1:0", "tls/127.0.0.1:0#iface=lo", "udp/[::1]:0?x=1"])
def test_a_listen_endpoint_on_port_0_is_refused(ep: str) -> None:
    with pytest.raises(ConfigError, match="--listen.*port 0 is no address"):
        RunOptions(listen=(ep,)).check()
    RunOptions(listen=("tcp/127.0.0.1:7447", "tcp/10.0.0.1:10")).check()  # named ports pass


def test_a_link_trace_file_that_cannot_be_read_is_refused_naming_the_link(tmp_path: Path) -> None:
    missing = tmp_path / "missing.csv"
    sc = Scenario(links=[{"name": "tr", "direction": "sensors", "trace": {"csv_path": str(missing), "column": "delay_s"}}])
    with pytest.raises(ConfigError, match=r"links\['tr'\]\.trace\.csv_path.*must name an existing CSV file"):
        check_trace_files(sc)
    bad = tmp_path / "bad.csv"
    bad.write_text("delay_s\n0.001\nabc\n-1\n", encoding="utf-8")
    with pytest.raises(ConfigError) as info:  # every row named with its value, under the link
        check_trace_files(Scenario(links=[{"name": "tr", "direction": "sensors",
                                           "trace": {"csv_path": str(bad), "column": "delay_s"}}]))
    assert [(n, v) for n, v, _ in info.value.problems] == [("links['tr'].trace bad.csv:3.delay_s", "abc"),
                                                          ("links['tr'].trace bad.csv:4.delay_s", "-1")]
    with pytest.raises(ConfigError) as info:  # a column the header lacks: the column named, not the file
        check_trace_files(Scenario(links=[{"name": "tr", "direction": "sensors",
                                           "trace": {"csv_path": str(bad), "column": "latency"}}]))
    assert info.value.name == "links['tr'].trace.column" and info.value.value == "latency"
    good = tmp_path / "good.csv"
    good.write_text("delay_s\n0.001\n0.002\n", encoding="utf-8")
    check_trace_files(Scenario(links=[{"name": "tr", "direction": "sensors",
                                       "trace": {"csv_path": str(good), "column": "delay_s"}}]))


def test_run_and_its_plan_refuse_a_missing_trace_file_before_making_the_run_directory(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    scenario = tmp_path / "sc.toml"
    scenario.write_text('[[links]]\nname = "up"\ndirection = "commands"\n[links.trace]\ncsv_path = "gone.csv"\n',
                        encoding="utf-8")
    assert main(["run", "--plan", "--can", "none", "--scenario", str(scenario)]) == 2
    assert "links['up'].trace.csv_path=" in capsys.readouterr().err
    out = tmp_path / "run"
    assert main(["run", "--can", "none", "--scenario", str(scenario), "--out", str(out), "--quiet"]) == 2
    assert "gone.csv" in capsys.readouterr().err and not out.exists()


def test_run_plan_says_why_auto_wires_the_arm_directly(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["run", "--plan", "--plant", "arm2"]) == 0
    captured = capsys.readouterr()
    assert "CAN path off: the arm2 torque limit 80 N·m" in captured.err and "bridge" not in captured.out
    assert main(["run", "--plan", "--plant", "arm2", "--can", "none"]) == 0  # asked for: nothing to explain
    assert "CAN path off" not in capsys.readouterr().err


def test_run_plan_json_prints_the_plan_a_run_writes(capsys: pytest.CaptureFixture[str]) -> None:
    from harness.wire.plan import RunPlan

    assert main(["run", "--plan", "--json", "--can", "none"]) == 0
    plan = RunPlan.model_validate_json(capsys.readouterr().out)
    assert [n.name for n in plan.nodes] == ["plant", "controller", "recorder"]
    assert main(["run", "--plan", "--can", "none"]) == 0
    assert not capsys.readouterr().out.lstrip().startswith("{")  # the table without --json


@pytest.mark.parametrize("bad", ["-5", "0", "nan", "inf"])
def test_replay_refuses_a_wait_timeout_that_is_no_time(tmp_path: Path, bad: str, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["replay", str(tmp_path / "none.mcap"), "--wait-for", "plant", f"--wait-timeout={bad}"]) == 2
    assert "--wait-timeout" in capsys.readouterr().err


@pytest.mark.parametrize("bad", ["a/b", "*", "**", "plant ", "pl$ant"])
def test_replay_refuses_a_wait_for_that_is_no_node_name(tmp_path: Path, bad: str,
                                                         capsys: pytest.CaptureFixture[str]) -> None:
    # before the recording is even opened: not a 30 s wait for a token no node declares, nor a
    # wildcard that any node's token matches
    assert main(["replay", str(tmp_path / "none.mcap"), "--wait-for", bad]) == 2
    assert f"--wait-for={bad!r}: must be a node name" in capsys.readouterr().err


def test_a_node_named_external_twice_is_refused() -> None:
    with pytest.raises(ConfigError, match="--external='plant': must name each node once"):
        RunOptions(external=("plant", "controller", "plant")).check()
    RunOptions(external=("plant", "controller")).check()


def test_a_node_refuses_a_run_dir_it_cannot_make_before_anything(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    afile = tmp_path / "afile"
    afile.write_text("", encoding="utf-8")
    for bad, rule in ((afile, "must be a directory (it names an existing file)"),
                      (afile / "x", "must be a directory this user can create")):
        assert main(["node", "recorder", "--run-dir", str(bad)]) == 2
        assert f"--run-dir='{bad}': {rule}" in capsys.readouterr().err


def test_a_node_refuses_an_empty_run_dir(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                        monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    assert main(["node", "recorder", "--run-dir", ""]) == 2
    assert "--run-dir='': must name a directory (it is empty" in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("given", [True, False])
def test_a_recorder_refuses_a_run_dir_holding_a_recording_before_it_starts(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch, given: bool) -> None:
    monkeypatch.chdir(tmp_path)
    (tmp_path / "run.mcap").write_bytes(b"an earlier run's recording")
    assert main(["node", "recorder", *(["--run-dir", str(tmp_path)] if given else [])]) == 2
    out = capsys.readouterr()
    assert f"--run-dir='{tmp_path}': must not hold a run.mcap already" in out.err, out.err
    assert "recorder ready" not in out.out + out.err  # refused before the node came up
    assert (tmp_path / "run.mcap").read_bytes() == b"an earlier run's recording"


@pytest.mark.parametrize("flag", ["--listen", "--connect"])
def test_run_names_the_flag_of_an_endpoint_that_is_none(flag: str, capsys: pytest.CaptureFixture[str]) -> None:
    """`run --listen foo` was refused as endpoint='foo', `--connect foo` inside the router's session error."""
    with pytest.raises(ConfigError, match=f"{flag}='foo': must be an endpoint like tcp/127.0.0.1:7447"):
        RunOptions(**{flag[2:]: ("foo",)}).check()  # type: ignore[arg-type]
    assert main(["run", "--plan", "--can", "none", flag, "tcp/"]) == 2
    assert f"{flag}='tcp/': must be an endpoint" in capsys.readouterr().err


def test_run_plan_refuses_a_node_named_external_twice(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["run", "--plan", "--external", "plant", "--external", "plant"]) == 2
    assert "--external='plant': must name each node once" in capsys.readouterr().err


@pytest.mark.parametrize("rig", [None, "other"])
def test_a_node_refuses_a_rig_that_is_not_its_plans(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                    rig: str | None) -> None:
    """`tarc-hil node plant --plan DIR/plan.json` of a run on rig lab9, without --rig (or with another):
    its token and start watch were on hil/rig0/… and its data on hil/lab9/…, so it said 'ready, rig rig0;
    waiting for start on hil/lab9/events' and the orchestrator never saw it. Refused before anything
    opens (the connect endpoint, port 0, would be refused next: without the check that is the error)."""
    from harness.wire.plan import standard_plan

    plan = tmp_path / "plan.json"
    plan.write_text(standard_plan("lab9").model_dump_json(), encoding="utf-8")
    assert main(["node", "plant", "--plan", str(plan), *(["--rig", rig] if rig else []),
                 "--connect", "tcp/127.0.0.1:0"]) == 2
    err = capsys.readouterr().err
    assert f"--rig={rig or 'rig0'!r}: must be the rig of --plan {plan}, 'lab9'" in err, err
    assert "give --rig lab9" in err and ("no --rig given" in err) == (rig is None)
