"""The bundle command (`tarc-hil security`): what it prints must work when pasted into a shell, bad
values are configuration errors before anything is written, and an existing bundle is kept."""

from __future__ import annotations

import io
import json
import shutil
import subprocess
from pathlib import Path

import pytest

from harness.cli.main import build_parser
from harness.cli.run import scenario_with_links
from harness.run.orchestrator import Orchestrator, RunOptions
from harness.run.security import MANIFEST, PLAN, load_security, main, run_security
from harness.scenario import load_scenario
from harness.wire.plan import RunPlan

from tests.conftest import REPO


def bundle_lines(capsys: pytest.CaptureFixture[str], *argv: str) -> dict[str, str]:
    """Run the bundle command; its printed lines by label (``LABEL: TEXT``; notes and warnings are
    lists under their label)."""
    assert main(list(argv)) == 0, capsys.readouterr().err
    lines: dict[str, str] = {}
    for line in capsys.readouterr().out.splitlines():
        label, _, text = line.partition(": ")
        lines[label] = f"{lines[label]}\n{text}" if label in lines else text
    return lines


def shell_argv(command: str) -> list[str]:
    """The argv a POSIX shell gives ``tarc-hil`` for a pasted ``command`` line."""
    sh = shutil.which("sh")
    assert sh is not None
    out = subprocess.run([sh, "-c", 'tarc_hil() { printf "%s\\0" "$@"; }\n' + command.replace("tarc-hil", "tarc_hil", 1)],
                         capture_output=True, text=True, check=True).stdout
    return ["tarc-hil", *out.split("\0")[:-1]]


def orchestrator_of(argv: list[str], tmp: Path) -> Orchestrator:
    """The orchestrator ``tarc-hil run ARGV`` configures (as harness.cli.run.cmd_run builds it)."""
    assert argv[:2] == ["tarc-hil", "run"]
    args = build_parser().parse_args(argv[1:])
    scenario = scenario_with_links(args)
    if args.rig is not None:
        scenario = scenario.with_overrides({"rig": args.rig})
    return Orchestrator(scenario, tmp / "run", RunOptions(
        external=tuple(args.external), listen=tuple(args.listen), can=args.can, record=not args.no_record,
        handle_signals=False, report=False, theory=False))


@pytest.mark.parametrize("flags", [
    ["--mode", "tls", "--router", "tls/10.0.0.2:7447"],  # the README's example (--can none, a recorder)
    ["--mode", "acl", "--router", "tcp/10.0.0.2:7447", "--no-record"],
    ["--mode", "tls", "--can", "udp_multicast", "--router", "tls/10.0.0.2:7447"],  # a bridge
    ["--scenario", str(REPO / "scenarios" / "secure.toml"), "--router", "tls/10.0.0.2:7447"],  # the scenario's mode
])
def test_the_printed_lines_run_the_plan_the_bundle_was_made_for(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                               flags: list[str]) -> None:
    bundle = tmp_path / "sec dir"  # a space: the lines must quote it
    out = bundle_lines(capsys, "--rig", "lab1", "--out", str(bundle), *flags)
    made_for = RunPlan.model_validate_json((bundle / PLAN).read_text())
    orch = orchestrator_of(shell_argv(out["orchestrator"]), tmp_path)
    assert orch.rig == "lab1" and [n.name for n in orch.plan.nodes] == [n.name for n in made_for.nodes]
    assert orch.plan.can == made_for.can or (orch.plan.can is not None and made_for.can is not None
                                             and orch.plan.can.bus == made_for.can.bus)
    assert set(orch.external) == {n.name for n in made_for.nodes}
    files = run_security(orch.scenario, orch.plan, tmp_path / "run")  # what the orchestrator loads: no ConfigError
    assert files.directory == bundle and files.mode == json.loads((bundle / MANIFEST).read_text())["mode"]
    assert orch.opts.listen == (out["orchestrator"].split("--listen ")[1].split()[0],)
    for node in made_for.nodes:
        argv = shell_argv(out[node.name])
        args = build_parser().parse_args(argv[1:])
        assert args.role == node.name and args.rig == "lab1"
        assert RunPlan.model_validate_json(Path(args.plan).read_text()) == made_for
        assert Path(args.zenoh_config) == files.configs[node.name] and args.zenoh_config.startswith("/")
        assert args.connect == [*files.connect[node.name], orch.opts.listen[0]]
        assert args.scenario == (flags[1] if flags[0] == "--scenario" else None)


def test_acl_connect_endpoints_survive_a_shell(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = bundle_lines(capsys, "--rig", "r7", "--out", str(tmp_path / "b"), "--mode", "acl",
                       "--listen", "plant=tcp/10.0.0.7:7450", "--listen", "recorder=tcp/10.0.0.9:7451",
                       "--router", "tcp/10.0.0.2:7447")
    files = load_security(tmp_path / "b", RunPlan.model_validate_json((tmp_path / "b" / PLAN).read_text()), "acl")
    argv = shell_argv(out["controller"])
    connects = [argv[i + 1] for i, a in enumerate(argv) if a == "--connect"]
    assert connects == [*files.connect["controller"], "tcp/10.0.0.2:7447"]
    assert connects[0] == "tcp/10.0.0.7:7450#exit_on_failure=false;retry_period_init_ms=100;retry_period_max_ms=1000"
    assert shell_argv(out["plant"])[-4:] == ["--connect", files.connect["plant"][0], "--connect", "tcp/10.0.0.2:7447"]


def test_every_listening_node_can_be_placed_and_loopback_defaults_are_warned(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = bundle_lines(capsys, "--rig", "r8", "--out", str(tmp_path / "a"), "--mode", "acl",
                       "--listen", "plant=tcp/10.0.0.7:7450")
    warnings = out["warning"]
    assert "recorder listens on tcp/127.0.0.1:" in warnings and "--listen recorder=tcp/HOST:PORT" in warnings
    assert "router endpoint tcp/127.0.0.1:7447 is loopback" in warnings and "plant listens" not in warnings

    out = bundle_lines(capsys, "--rig", "r8", "--out", str(tmp_path / "b"), "--mode", "acl", "--router",
                       "tcp/10.0.0.2:7447", "--listen", "plant=tcp/10.0.0.7:7450", "--listen", "recorder=tcp/10.0.0.9:7451")
    assert "warning" not in out
    manifest = json.loads((tmp_path / "b" / MANIFEST).read_text())["identities"]
    assert manifest["recorder"]["listen"] == ["tcp/10.0.0.9:7451"]
    assert [c.split("#")[0] for c in manifest["plant"]["connect"]] == ["tcp/10.0.0.9:7451"]
    assert [c.split("#")[0] for c in manifest["controller"]["connect"]] == ["tcp/10.0.0.7:7450", "tcp/10.0.0.9:7451"]

    out = bundle_lines(capsys, "--rig", "r8", "--out", str(tmp_path / "c"), "--mode", "tls", "--router",
                       "tls/10.0.0.2:7447", "--listen", "plant=tls/10.0.0.7:7450")
    assert "warning" not in out and "controller, recorder listen on loopback" in out["note"]

    out = bundle_lines(capsys, "--rig", "r8", "--out", str(tmp_path / "d"), "--mode", "acl", "--router",
                       "tcp/10.0.0.2:7447", "--listen", "plant=tcp/127.0.0.1:7450", "--listen", "recorder=tcp/10.0.0.9:7451")
    assert out["warning"] == ("plant listens on tcp/127.0.0.1:7450, loopback: controller cannot connect to it from "
                              "another host; give --listen plant=tcp/HOST:PORT for a multi-host run")


@pytest.mark.parametrize("flags, value, rule", [
    (["--mode", "acl", "--listen", "bogus=tcp/1.2.3.4:1"], "bogus=tcp/1.2.3.4:1", "must name a node that listens"),
    (["--mode", "acl", "--listen", "controller=tcp/1.2.3.4:1"], "controller=tcp/1.2.3.4:1", "controller accepts no"),
    (["--mode", "tls", "--listen", "orchestrator=tls/1.2.3.4:1"], "orchestrator=tls/1.2.3.4:1", "--router"),
    (["--mode", "acl", "--listen", "plant=garbage"], "plant=garbage", "must be PROTO/HOST:PORT"),
    (["--mode", "acl", "--listen", "plant"], "plant", "must be NODE=ENDPOINT"),
    (["--mode", "tls", "--listen", "plant=tcp/1.2.3.4:1"], "plant=tcp/1.2.3.4:1", "must use the tls/ protocol"),
    (["--mode", "acl", "--listen", "plant=tls/1.2.3.4:1"], "plant=tls/1.2.3.4:1", "must use the tcp/ protocol"),
    (["--mode", "acl", "--listen", "plant=tcp/1.2.3.4:0"], "plant=tcp/1.2.3.4:0", "must name a port"),
    (["--mode", "acl", "--listen", "plant=tcp/1.2.3.4:1", "--listen", "plant=tcp/1.2.3.4:2"], "plant=tcp/1.2.3.4:2",
     "second endpoint"),
    (["--mode", "tls", "--host", ""], "", "must be an IP address or a DNS name"),
    (["--mode", "tls", "--host", "not a host!"], "not a host!", "must be an IP address or a DNS name"),
    (["--mode", "acl", "--host", "plant.lab"], "plant.lab", "is for tls mode only"),
    (["--mode", "acl", "--router", "udp/1.2.3.4:7447"], "udp/1.2.3.4:7447", "must use the tcp/ protocol"),
    (["--mode", "tls", "--router", "garbage"], "garbage", "must be PROTO/HOST:PORT"),
])
def test_bad_values_are_config_errors_before_anything_is_written(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], flags: list[str], value: str, rule: str) -> None:
    out = tmp_path / "b"
    assert main(["--rig", "r9", "--out", str(out), *flags]) == 2
    err = capsys.readouterr().err
    assert f"={value!r}: " in err and rule in err, err
    assert not out.exists()


def test_an_empty_out_is_refused_not_the_current_directory(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                           monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    mode_before = tmp_path.stat().st_mode
    assert main(["--rig", "r9", "--out", "", "--mode", "tls"]) == 2
    err = capsys.readouterr().err
    assert "--out='': must name a directory" in err, err
    assert list(tmp_path.iterdir()) == [] and tmp_path.stat().st_mode == mode_before  # nothing written, no chmod


def test_an_out_that_is_a_file_is_named_by_its_flag(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    f = tmp_path / "a-file"
    f.write_text("x")
    assert main(["--rig", "r9", "--out", str(f), "--mode", "tls"]) == 2
    assert f"--out='{f}': must be a directory (it names a file)" in capsys.readouterr().err
    assert f.read_text() == "x"


def test_every_problem_is_named_at_once(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["--out", str(tmp_path / "b"), "--mode", "tls", "--listen", "bogus=tls/h:1", "--host", "",
                 "--router", "udp/h:1"]) == 2
    err = capsys.readouterr().err
    assert "--listen='bogus=tls/h:1'" in err and "--host=''" in err and "--router='udp/h:1'" in err


@pytest.mark.parametrize("mode", ["acl", "tls"])
def test_an_existing_bundle_is_kept_unless_forced(tmp_path: Path, capsys: pytest.CaptureFixture[str], mode: str) -> None:
    out = tmp_path / "b"
    assert main(["--rig", "r10", "--out", str(out), "--mode", mode]) == 0
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    capsys.readouterr()
    assert main(["--rig", "r10", "--out", str(out), "--mode", mode]) == 2
    err = capsys.readouterr().err
    assert f"--out={str(out)!r}: already holds a bundle" in err and "--force" in err
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before  # nothing regenerated
    assert main(["--rig", "r10", "--out", str(out), "--mode", mode, "--force"]) == 0
    assert (out / "plant.json5").read_bytes() != before["plant.json5"]  # new credentials


def test_force_removes_the_earlier_bundles_files_and_keeps_the_rest(tmp_path: Path,
                                                                    capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "b"
    assert main(["--rig", "r11", "--out", str(out), "--mode", "acl", "--can", "udp_multicast"]) == 0
    old = {p.name for p in out.iterdir()}
    assert "bridge.json5" in old and any(n.endswith(".users") for n in old), old
    (out / "notes.txt").write_text("mine")
    capsys.readouterr()
    assert main(["--rig", "r11", "--out", str(out), "--mode", "tls", "--force"]) == 0  # no bridge, no .users
    printed = capsys.readouterr().out
    now = {p.name for p in out.iterdir()}
    gone = sorted(old - now)
    assert "bridge.json5" in gone and not any(n.endswith(".users") for n in now), now
    assert "notes.txt" in now and (out / "notes.txt").read_text() == "mine"
    assert f"note: --force removed the earlier bundle's {', '.join(gone)} (no part of the new bundle)" in printed
    assert load_security(out, RunPlan.model_validate_json((out / PLAN).read_text()), "tls").mode == "tls"


def test_force_is_documented_in_the_help(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        build_parser().parse_args(["security", "--help"])
    assert "--force" in capsys.readouterr().out


def test_the_orchestrators_hint_for_an_external_node_survives_a_shell(tmp_path: Path) -> None:
    """`tarc-hil run` with acl and an external controller prints the flags that node needs."""
    shown = io.StringIO()
    scenario = load_scenario(None, {"rig": "r11", "transport.security": "acl"})
    orch = Orchestrator(scenario, tmp_path / "run", RunOptions(
        external=("plant", "controller"), can="none", record=False, theory=False, handle_signals=False, report=False,
        progress=shown, progress_line=False))
    orch.configure()
    orch.spawn()  # every node external: it only says what they need
    hint = next(line for line in shown.getvalue().splitlines() if "controller needs: " in line)
    argv = shell_argv("tarc-hil " + hint.split("controller needs: ", 1)[1])
    assert argv[1:] == orch.security.node_args("controller") and any(";" in a for a in argv)
