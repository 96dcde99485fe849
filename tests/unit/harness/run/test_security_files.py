"""The credentials on disk: permissions, who may connect to whom, bundles, and no secret leaking."""

from __future__ import annotations

import base64
import json
import stat
from pathlib import Path

import pytest

from controller.errors import ConfigError
from harness.run.security import load_security, main, prepare_security, run_security
from harness.scenario import load_scenario
from harness.transport.certs import common_name_of
from harness.transport.security import direct_links, redacted, session_config, with_scheme
from harness.wire.plan import standard_plan


def mode_of(p: Path) -> int:
    return stat.S_IMODE(p.stat().st_mode)


def secrets_of(files) -> list[str]:  # type: ignore[no-untyped-def]
    out = []
    for path in files.configs.values():
        conf = json.loads(path.read_text())
        pw = conf.get("transport", {}).get("auth", {}).get("usrpwd", {}).get("password")
        if pw:
            out.append(pw)
        key = conf.get("transport", {}).get("link", {}).get("tls", {}).get("listen_private_key_base64")
        if key:
            out.append(key)
    return out


def test_acl_files_are_private_and_each_acceptor_knows_only_who_connects_to_it(tmp_path: Path) -> None:
    plan = standard_plan("r1")
    files = prepare_security(plan, "acl", tmp_path / "security")
    d = tmp_path / "security"
    assert mode_of(d) == 0o700
    assert sorted(p.name for p in d.iterdir()) == ["controller.json5", "manifest.json", "orchestrator.json5",
                                                   "orchestrator.users", "plant.json5", "plant.users"]
    assert all(mode_of(p) == 0o600 for p in d.iterdir())
    users = {p.stem: [line.split(":")[0] for line in p.read_text().splitlines()] for p in d.glob("*.users")}
    assert users == {"orchestrator": ["plant", "controller"], "plant": ["controller"]}
    assert direct_links(plan) == [("plant", "controller")]
    plant = json.loads(files.configs["plant"].read_text())
    controller = json.loads(files.configs["controller"].read_text())
    assert plant["listen"]["endpoints"] == files.listen["plant"] and controller["listen"]["endpoints"] == []
    assert plant["scouting"]["gossip"]["enabled"] is False
    assert plant["transport"]["auth"]["usrpwd"]["user"] == "plant"
    assert "dictionary_file" not in controller["transport"]["auth"]["usrpwd"]  # nobody connects to it
    assert files.connect["controller"][0].startswith(files.listen["plant"][0] + "#exit_on_failure=false")
    assert files.node_args("controller") == ["--zenoh-config", str(files.configs["controller"]),
                                             "--connect", files.connect["controller"][0]]
    assert len({c["id"] for c in (plant, controller, json.loads(files.configs["orchestrator"].read_text()))}) == 3
    manifest = (d / "manifest.json").read_text()
    assert all(s not in manifest for s in secrets_of(files))
    assert len(set(secrets_of(files))) == 3  # one password per identity


def test_tls_files_hold_one_certificate_per_identity_from_one_ca(tmp_path: Path) -> None:
    plan = standard_plan("r2")
    files = prepare_security(plan, "tls", tmp_path / "s")
    cas = set()
    for who, path in files.configs.items():
        tls = json.loads(path.read_text())["transport"]["link"]["tls"]
        assert common_name_of(base64.b64decode(tls["listen_certificate_base64"])) == who
        assert tls["enable_mtls"] is True
        cas.add(tls["root_ca_certificate_base64"])
        assert json.loads(path.read_text())["transport"]["link"]["protocols"] == ["tls"]
    assert len(cas) == 1
    assert files.listen["plant"] == ["tls/127.0.0.1:0"] and files.connect["controller"] == []


def test_a_bundle_is_checked_against_the_run(tmp_path: Path) -> None:
    plan = standard_plan("r3")
    prepare_security(plan, "tls", tmp_path / "b")
    loaded = load_security(tmp_path / "b", plan, "tls")
    assert loaded.configs["plant"] == tmp_path / "b" / "plant.json5"
    with pytest.raises(ConfigError) as e:
        load_security(tmp_path / "b", standard_plan("other"), "acl")
    assert "holds 'tls' credentials" in str(e.value) and "made for rig 'r3'" in str(e.value)
    with pytest.raises(ConfigError, match="must hold a manifest.json"):
        load_security(tmp_path / "nothing", plan, "tls")
    (tmp_path / "b" / "plant.json5").unlink()
    with pytest.raises(ConfigError, match="has no config for plant"):
        load_security(tmp_path / "b", plan, "tls")


def test_an_external_nodes_file_is_needed_on_its_own_host_only(tmp_path: Path) -> None:
    """docs/security.md: copy to each host the files of who runs there (the orchestrator's too). The
    orchestrator's host of a run whose plant is --external holds no plant.json5: the bundle is still
    the run's (its manifest names the plant), and only the files of what starts here are needed."""
    prepare_security(standard_plan("r6", record=True), "tls", tmp_path / "b")
    (tmp_path / "b" / "plant.json5").unlink()  # on the plant's host, not this one
    loaded = load_security(tmp_path / "b", standard_plan("r6", external=("plant",), record=True), "tls")
    assert loaded.node_args("plant") == ["--zenoh-config", str(tmp_path / "b" / "plant.json5")]
    (tmp_path / "b" / "controller.json5").unlink()  # spawned here: its file must be here
    with pytest.raises(ConfigError, match=r"has no config for controller \(no controller.json5 here"):
        load_security(tmp_path / "b", standard_plan("r6", external=("plant",), record=True), "tls")


def test_the_scenario_decides_generated_or_bundled(tmp_path: Path) -> None:
    sc = load_scenario(None, {"rig": "r4"}).resolved()
    plan = standard_plan("r4")
    assert run_security(sc, plan, tmp_path).mode == "off" and not (tmp_path / "security").exists()
    acl = run_security(sc.with_overrides({"transport.security": "acl"}), plan, tmp_path)
    assert acl.directory == tmp_path / "security" and acl.configs["plant"].is_file()
    prepare_security(plan, "tls", tmp_path / "bundle")
    bundled = run_security(sc.with_overrides({"transport.security": "tls",
                                              "transport.security_dir": str(tmp_path / "bundle")}), plan, tmp_path)
    assert bundled.directory == tmp_path / "bundle"


def test_a_bundle_without_its_mode_is_refused_not_ignored(tmp_path: Path) -> None:
    """`tarc-hil run --set transport.security_dir=DIR` without transport.security (default off) ran
    unsecured, plain TCP, the bundle silently ignored: a configuration error naming both settings."""
    plan = standard_plan("r7")
    prepare_security(plan, "tls", tmp_path / "bundle")
    sc = load_scenario(None, {"rig": "r7", "transport.security_dir": str(tmp_path / "bundle")}).resolved()
    with pytest.raises(ConfigError) as e:
        run_security(sc, plan, tmp_path / "run")
    assert f"transport.security_dir={str(tmp_path / 'bundle')!r}" in str(e.value)
    assert 'needs transport.security = "acl" or "tls"' in str(e.value)
    assert not (tmp_path / "run" / "security").exists()


def test_bad_inputs_are_named(tmp_path: Path) -> None:
    plan = standard_plan("r5")
    with pytest.raises(ConfigError, match="transport.security='tls ': must be one of off, acl, tls"):
        prepare_security(plan, "tls ", tmp_path)
    with pytest.raises(ConfigError, match="security identity='rogue'"):
        session_config(plan, "tls", "rogue")
    with pytest.raises(ConfigError, match="acl mode needs a password"):
        session_config(plan, "acl", "plant", zids={"orchestrator": "a" * 32, "plant": "b" * 32, "controller": "c" * 32})
    f = tmp_path / "file"
    f.write_text("")
    with pytest.raises(ConfigError, match="must be a directory"):
        prepare_security(plan, "acl", f)
    with pytest.raises(ConfigError, match="transport.security"):
        load_scenario(None, {"transport.security": "on"})
    assert with_scheme("tcp/127.0.0.1:1", "tls") == "tls/127.0.0.1:1" and with_scheme("tls/h:1", "acl") == "tcp/h:1"
    assert with_scheme("udp/h:1", "tls") == "udp/h:1"


def test_redacted_hides_every_secret(tmp_path: Path) -> None:
    for mode in ("acl", "tls"):
        files = prepare_security(standard_plan("r6"), mode, tmp_path / mode)
        for path in files.configs.values():
            shown = json.dumps(redacted(json.loads(path.read_text())))
            assert all(s not in shown for s in secrets_of(files))
            assert "<redacted>" in shown


def test_the_bundle_command_prints_every_nodes_command_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code = main(["--rig", "r7", "--out", str(tmp_path / "b"), "--mode", "acl", "--listen", "plant=tcp/10.0.0.7:7450",
                 "--router", "tcp/10.0.0.2:7447"])
    out = capsys.readouterr().out
    assert code == 0
    assert "controller: tarc-hil node controller" in out and "--connect 'tcp/10.0.0.7:7450#exit_on_failure=false" in out
    assert "--connect tcp/10.0.0.2:7447" in out
    assert json.loads((tmp_path / "b" / "plant.json5").read_text())["listen"]["endpoints"] == ["tcp/10.0.0.7:7450"]
    assert main(["--out", str(tmp_path / "c")]) == 2  # the default scenario's security is off: say so
    assert "must be acl or tls" in capsys.readouterr().err
