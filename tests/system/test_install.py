"""`amrd install-service`: what it writes under a prefix, that an edited file is kept, that --dry-run writes
nothing, and that systemd-analyze accepts the installed unit."""
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.no_deadline  # install-service writes files and exits


def amrd(*args, timeout=60):
    exe = Path(sys.executable).parent / "amrd"
    if not exe.exists():
        pytest.skip("the amrd console script is not installed in this environment")
    return subprocess.run([str(exe), *args], capture_output=True, text=True, timeout=timeout)


def test_dry_run_writes_nothing(tmp_path):
    r = amrd("install-service", "--dry-run", "--prefix", str(tmp_path))
    assert r.returncode == 0, r.stderr
    assert "would write" in r.stdout and "amrd.service" in r.stdout and "next:" in r.stdout
    assert list(tmp_path.iterdir()) == []


def test_prefix_install_files_and_unit_verifies(tmp_path):
    r = amrd("install-service", "--prefix", str(tmp_path), "--build", "snake-n8")
    assert r.returncode == 0, r.stderr
    # the system user line says which user and who creates it (it read "user   (not created under --prefix)")
    assert "user   amrd not created under --prefix" in r.stdout and "creates it" in r.stdout
    unit = tmp_path / "etc/systemd/system/amrd.service"
    text = unit.read_text()
    exe = Path(sys.executable).parent / "amrd"
    assert f"ExecStart={exe.resolve()} run" in text or f"ExecStart={exe} run" in text
    assert "Environment=AMRD_BUILD=snake-n8" in text
    assert (tmp_path / "etc/systemd/network/80-can0.network").read_text().count("Name=can0") == 1
    build = tmp_path / "etc/amrd/snake-n8.yaml"
    assert build.is_file() and (build.stat().st_mode & 0o777) == 0o640
    assert (tmp_path / "etc/amrd/zenoh-robot.json5").is_file()
    assert (tmp_path / "etc/amrd/zenoh-users.txt").read_text().startswith("amrd:")
    assert (tmp_path / "usr/share/doc/amrd/service.md").is_file()  # the unit's Documentation= target
    assert "Documentation=file:/usr/share/doc/amrd/service.md" in text
    import yaml

    doc = yaml.safe_load(build.read_text())
    assert doc["name"] == "snake-n8" and doc["can"]["interface"] == "socketcan" and doc["can"]["channel"] == "can0"
    assert doc["zenoh"]["config_file"] == "/etc/amrd/zenoh-robot.json5"
    if shutil.which("systemd-analyze"):
        v = subprocess.run(["systemd-analyze", "verify", str(unit)], capture_output=True, text=True, timeout=60)
        problems = [ln for ln in (v.stderr + v.stdout).splitlines() if "amrd.service" in ln]
        assert v.returncode == 0 and not problems, v.stderr


def test_edited_file_is_kept_and_shipped_version_beside_it(tmp_path):
    assert amrd("install-service", "--prefix", str(tmp_path)).returncode == 0
    build = tmp_path / "etc/amrd/paper-n8.yaml"
    edited = build.read_text() + "\n# my robot\n"
    build.write_text(edited)
    r = amrd("install-service", "--prefix", str(tmp_path))
    assert r.returncode == 0, r.stderr
    assert build.read_text() == edited
    assert (tmp_path / "etc/amrd/paper-n8.yaml.dist").is_file()
    assert "kept" in r.stdout and "same" in r.stdout


def test_bad_build_and_unwritable_prefix_one_line(tmp_path):
    r = amrd("install-service", "--prefix", str(tmp_path), "--build", "no-such-build")
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1 and "--build" in r.stderr
    blocker = tmp_path / "file"
    blocker.write_text("x")
    r = amrd("install-service", "--prefix", str(blocker))
    assert r.returncode == 2 and "Traceback" not in r.stderr and len(r.stderr.strip().splitlines()) == 1


def _unit_verifies(unit: Path) -> None:
    if shutil.which("systemd-analyze"):
        v = subprocess.run(["systemd-analyze", "verify", str(unit)], capture_output=True, text=True, timeout=60)
        problems = [ln for ln in (v.stderr + v.stdout).splitlines() if "amrd.service" in ln]
        assert v.returncode == 0 and not problems, v.stderr


def _network(path: Path) -> dict:
    """A .network file as {section: {key: value}}."""
    out, sec = {}, None
    for ln in path.read_text().splitlines():
        if ln.startswith("["):
            sec = out.setdefault(ln.strip("[]"), {})
        elif "=" in ln and not ln.startswith("#"):
            k, v = ln.split("=", 1)
            sec[k] = v
    return out


def _build_file(tmp_path: Path, name: str, base: str = "paper-n8", **sections) -> Path:
    import yaml

    from amrd.build.config import load_build

    doc = dict(load_build(base).raw)
    doc.update(sections)
    p = tmp_path / f"{name}.yaml"
    p.write_text(yaml.safe_dump(doc, sort_keys=False))
    return p


def test_classic_build_network_and_unit(tmp_path):
    r = amrd("install-service", "--prefix", str(tmp_path / "root"))
    assert r.returncode == 0, r.stderr
    root = tmp_path / "root"
    net = _network(root / "etc/systemd/network/80-can0.network")
    assert net["Match"] == {"Name": "can0"}
    assert net["CAN"]["BitRate"] == "1M" and "DataBitRate" not in net["CAN"] and "FDMode" not in net["CAN"]
    unit = (root / "etc/systemd/system/amrd.service").read_text()
    assert "BindsTo=sys-subsystem-net-devices-can0.device\n" in unit
    assert "After=network.target sys-subsystem-net-devices-can0.device\n" in unit
    assert "RestartPreventExitStatus=2" in unit and "Restart=on-failure" in unit
    _unit_verifies(root / "etc/systemd/system/amrd.service")


def test_fd_two_bus_build_given_as_a_path_keeps_its_sections(tmp_path):
    can = {"interface": "socketcan", "channel": "can0", "bitrate": 500000, "fd": True, "data_bitrate": 2000000,
           "buses": [{"channel": "can0", "nodes": [1, 2, 3, 4]}, {"channel": "can1", "nodes": [5, 6, 7, 8]}]}
    zenoh = {"robot": "amr9", "mode": "peer", "listen": ["tcp/127.0.0.1:7449"]}
    realtime = {"sched_fifo_priority": 0, "freeze_gc": False}
    src = _build_file(tmp_path, "robot9", can=can, zenoh=zenoh, realtime=realtime)
    root = tmp_path / "root"
    r = amrd("install-service", "--prefix", str(root), "--build", str(src))
    assert r.returncode == 0, r.stderr
    installed = root / "etc/amrd/robot9.yaml"
    assert installed.read_bytes() == src.read_bytes()  # the user's file as it is: can, zenoh, realtime kept
    assert [p.name for p in (root / "etc/amrd").iterdir() if p.suffix == ".yaml"] == ["robot9.yaml"]
    for ch in ("can0", "can1"):
        net = _network(root / f"etc/systemd/network/80-{ch}.network")
        assert net["Match"] == {"Name": ch}
        assert net["CAN"]["BitRate"] == "500K" and net["CAN"]["DataBitRate"] == "2M" and net["CAN"]["FDMode"] == "yes"
    unit = (root / "etc/systemd/system/amrd.service").read_text()
    devs = "sys-subsystem-net-devices-can0.device sys-subsystem-net-devices-can1.device"
    assert f"BindsTo={devs}\n" in unit and f"After=network.target {devs}\n" in unit
    assert "Environment=AMRD_BUILD=robot9\n" in unit and "/etc/amrd/${AMRD_BUILD}.yaml" in unit
    assert "//" not in unit.split("ExecStart=")[1].splitlines()[0]
    _unit_verifies(root / "etc/systemd/system/amrd.service")
    check = amrd("check-config", str(installed))
    assert check.returncode == 0 and "ok" in check.stdout, check.stdout + check.stderr


def test_credentials_random_0600_created_once(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    for root in (a, b):
        assert amrd("install-service", "--prefix", str(root)).returncode == 0
    pws = []
    for root in (a, b):
        users = root / "etc/amrd/zenoh-users.txt"
        conf = root / "etc/amrd/zenoh-robot.json5"
        for f in (users, conf):
            assert (f.stat().st_mode & 0o777) == 0o600, f
        user, pw = users.read_text().strip().split(":", 1)
        assert user == "amrd" and len(pw) >= 24 and "change-me" not in conf.read_text()
        assert f'password: "{pw}"' in conf.read_text() and "@AMRD_ZENOH_PASSWORD@" not in conf.read_text()
        pws.append(pw)
    assert pws[0] != pws[1]
    before = (a / "etc/amrd/zenoh-users.txt").read_text()
    r = amrd("install-service", "--prefix", str(a))
    assert r.returncode == 0 and (a / "etc/amrd/zenoh-users.txt").read_text() == before  # created once
    assert not (a / "etc/amrd/zenoh-users.txt.dist").exists() and "never replaced" in r.stdout


@pytest.mark.parametrize("exe, setting", [("/tmp/venv/bin/amrd", "PrivateTmp"), ("/var/tmp/x/amrd", "PrivateTmp"),
                                          ("/home/ops/.venv/bin/amrd", "ProtectHome"), ("/root/amrd", "ProtectHome")])
def test_exec_start_hidden_by_the_sandbox_is_refused(tmp_path, exe, setting):
    r = amrd("install-service", "--prefix", str(tmp_path), "--exec-start", exe)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert setting in r.stderr and exe in r.stderr
    assert list(tmp_path.iterdir()) == []


def test_exec_start_interpreter_hidden_is_refused(tmp_path):
    script = tmp_path / "amrd"
    script.write_text("#!/home/ops/venv/bin/python3\nimport sys\n")
    r = amrd("install-service", "--prefix", str(tmp_path / "root"), "--exec-start", str(script))
    if str(tmp_path).startswith("/tmp"):
        assert r.returncode == 2 and "PrivateTmp" in r.stderr
    else:
        assert r.returncode == 2 and "its interpreter /home/ops/venv/bin/python3" in r.stderr and "ProtectHome" in r.stderr


def test_sandbox_problem_pure():
    from amrd.cli.install_plan import sandbox_problem

    unit = "[Service]\nPrivateTmp=true\nProtectHome=false\n"
    assert sandbox_problem(unit, {"ExecStart": "/tmp/a/amrd"})
    assert sandbox_problem(unit, {"ExecStart": "/home/a/amrd"}) is None  # ProtectHome off: visible
    assert sandbox_problem(unit, {"ExecStart": "/tmpfoo/amrd"}) is None
    assert sandbox_problem(unit, {"ExecStart": "/opt/amrd/venv/bin/amrd"}) is None


def test_config_error_exit_code_is_2(tmp_path):
    """RestartPreventExitStatus=2 in the unit relies on it: a bad build file is exit 2 for `amrd run`."""
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: x\ngeometry: {n: -1}\n")
    r = amrd("run", "--config", str(bad), timeout=120)
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
    r = amrd("run", "--config", str(tmp_path / "missing.yaml"), timeout=120)
    assert r.returncode == 2, r.stderr


def test_build_name_from_a_bad_stem_refused(tmp_path):
    p = _build_file(tmp_path, "my robot")
    r = amrd("install-service", "--prefix", str(tmp_path / "root"), "--build", str(p))
    assert r.returncode == 2 and "rename the file" in r.stderr and len(r.stderr.strip().splitlines()) == 1
