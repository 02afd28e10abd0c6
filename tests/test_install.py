"""`amrd install-service`: what it writes under a prefix, that an edited file is kept, that --dry-run writes
nothing, and that systemd-analyze accepts the installed unit."""
import shutil
import subprocess
import sys
from pathlib import Path

import pytest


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
    unit = tmp_path / "etc/systemd/system/amrd.service"
    text = unit.read_text()
    exe = Path(sys.executable).parent / "amrd"
    assert f"ExecStart={exe.resolve()} run" in text or f"ExecStart={exe} run" in text
    assert "Environment=AMRD_BUILD=snake-n8" in text
    assert (tmp_path / "etc/systemd/network/80-can0.network").read_text().count("Name=can0") == 1
    build = tmp_path / "etc/amrd/snake-n8.yaml"
    assert build.is_file() and (build.stat().st_mode & 0o777) == 0o640
    assert (tmp_path / "etc/amrd/zenoh-robot.json5").is_file()
    assert (tmp_path / "etc/amrd/zenoh-users.txt").read_text() == ""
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
