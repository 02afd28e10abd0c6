"""Files a later run reads survive a kill of their writer at any instant: a child process rewrites one file
over and over through `amrd.atomicfile.write_atomic` (the calibrated build's writer, the HIL's metrics JSON
and `amrd install-service` use it) and is SIGKILLed at random instants; the file is then always the old or
the new content, whole and parseable. The same for the calibrated build's create-only write."""
from __future__ import annotations

import json
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from amrd.atomicfile import write_atomic
from amrd.commission.report import write_new

pytestmark = pytest.mark.no_deadline  # kills its writer at random instants: no deadline

ROOT = Path(__file__).resolve().parents[2]
KILLS = 40

WRITER = """
import json, sys
from amrd.atomicfile import write_atomic
path, n = sys.argv[1], 0
print("ready", flush=True)
while True:
    n += 1
    doc = {"n": n, "fill": [n] * 40000}
    write_atomic(path, json.dumps(doc))
"""


def versions(path: Path) -> int:
    """The `n` of the whole, parseable document at `path` (fails on a torn or foreign file)."""
    doc = json.loads(path.read_text())
    assert doc["fill"] == [doc["n"]] * 40000
    return doc["n"]


def test_write_atomic_killed_at_random_instants_leaves_the_old_or_the_new_file(tmp_path):
    path = tmp_path / "metrics.json"
    write_atomic(path, json.dumps({"n": 0, "fill": [0] * 40000}))
    rng = random.Random(24)
    seen = [0]
    for _ in range(KILLS):
        p = subprocess.Popen([sys.executable, "-c", WRITER, str(path)], cwd=ROOT, stdout=subprocess.PIPE)
        assert p.stdout.readline().strip() == b"ready"
        time.sleep(rng.uniform(0.0, 0.15))  # a write takes ~ms: the kill lands anywhere in one
        p.send_signal(signal.SIGKILL)
        p.wait(timeout=10)
        p.stdout.close()
        seen.append(versions(path))  # old or new: always whole
    # the writer did rewrite the file (the kills were not all before the first write)
    assert any(n > 0 for n in seen)
    leftovers = [q.name for q in tmp_path.iterdir() if q.name != path.name]
    assert all(q.startswith(".metrics.json.") and q.endswith(".tmp") for q in leftovers)


NEW_WRITER = """
import sys
from pathlib import Path
from amrd.commission.report import write_new
body = Path(sys.argv[2]).read_text()
print("ready", flush=True)
write_new(sys.argv[1], body)
"""


def test_calibrated_build_write_new_killed_leaves_no_file_or_the_whole_build(tmp_path):
    body = yaml.safe_dump({"calibration": {"yaw_offset_rad": [0.01 * k for k in range(8)], "verified": True},
                           "pad": ["x" * 200] * 3000})
    src = tmp_path / "body.yaml"
    src.write_text(body)
    rng = random.Random(7)
    outcomes = set()
    for i in range(KILLS // 2):
        out = tmp_path / f"cal{i}.yaml"
        p = subprocess.Popen([sys.executable, "-c", NEW_WRITER, str(out), str(src)], cwd=ROOT, stdout=subprocess.PIPE)
        assert p.stdout.readline().strip() == b"ready"
        time.sleep(rng.uniform(0.0, 0.01))
        p.send_signal(signal.SIGKILL)
        p.wait(timeout=10)
        p.stdout.close()
        if out.exists():
            assert out.read_text() == body
            outcomes.add("whole")
        else:
            outcomes.add("absent")
    assert outcomes <= {"whole", "absent"} and outcomes  # never a partial file


def test_write_new_refuses_an_existing_file_and_leaves_it(tmp_path):
    out = tmp_path / "cal.yaml"
    out.write_text("operator: file\n")
    with pytest.raises(FileExistsError):
        write_new(out, "calibration: {}\n")
    assert out.read_text() == "operator: file\n"
    assert [q.name for q in tmp_path.iterdir()] == ["cal.yaml"]  # no temporary file left behind
