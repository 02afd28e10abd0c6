"""`amrd run` runs what `check-config` accepts: a build at the edges of its ranges (the highest node ids,
a robot name with dots, the longest selection lead) checked, then run as a process for 1.5 s on a
virtual bus (the refusals, in process: tests/unit/amrd/test_hardening_input.py)."""
from __future__ import annotations

import copy
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

import firmware_protocol as fp
from amrd.build.config import load_build

ROOT = Path(__file__).resolve().parents[2]


def doc():
    return copy.deepcopy(load_build("paper-n8").raw)


def write(tmp_path, name, d) -> Path:
    p = tmp_path / name
    p.write_text(yaml.safe_dump(d))
    return p


def _amrd(*args):
    return subprocess.run([sys.executable, "-m", "amrd.cli.main", *args], capture_output=True, text=True, timeout=120,
                          cwd=ROOT)


@pytest.mark.slow
def test_run_runs_what_check_config_accepts(tmp_path):
    from amrd.io.zenoh.config import free_port

    d = doc()
    d["zenoh"]["robot"] = "lab-3.left"
    d["can"]["node_ids"] = list(range(fp.MAX_NODES, fp.MAX_NODES - d["geometry"]["n"], -1))
    d["realtime"].update(selection_worker="inline", selection_lead_s=0.99 * d["control"]["dT"])
    f = write(tmp_path, "edge.yaml", d)
    c = _amrd("check-config", str(f))
    assert c.returncode == 0 and c.stderr == "", c.stderr
    r = _amrd("run", "--config", str(f), "--can-interface", "virtual", "--can-channel", f"hi-{time.monotonic_ns()}",
              "--zenoh-listen", f"tcp/127.0.0.1:{free_port()}", "--max-seconds", "1.5")
    assert r.returncode == 0 and "Traceback" not in r.stderr, r.stderr
    assert "robot lab-3.left" in r.stderr and "stopped in IDLE" in r.stderr
