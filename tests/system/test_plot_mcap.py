"""`amrctl plot` reads the MCAP files `amrctl record --format mcap` writes, as it reads JSON lines: the same
figures from the same telemetry, the build from the file's attachment; a file cut short still plots."""
from __future__ import annotations

import json

import pytest

pytest.importorskip("foxglove")
pytest.importorskip("mcap")

from amrd.testing.inprocess import run_amrctl as run  # noqa: E402
from amrd.ctl import foxglove_scene as fs  # noqa: E402
from amrd.ctl.mcap_read import TOPIC_TELEMETRY, mcap_lines  # noqa: E402
from test_amrctl import FakeDaemon  # noqa: E402

FIGURES = ["indicators.png", "motion.png", "phi.png", "phi_dot.png", "rho_dot.png", "w.png"]


@pytest.fixture(scope="module")
def fake():
    d = FakeDaemon()
    yield d
    d.close()




def test_topic_is_the_live_views():
    assert TOPIC_TELEMETRY == fs.TOPIC_TELEMETRY


def test_record_mcap_then_plot(fake, tmp_path):
    path = tmp_path / "run.mcap"
    th = fake.publish(duration=6.0)
    rc, _, err = run(fake.args + ["record", str(path), "--format", "mcap", "--duration", "1.5"])
    fake.stopping.set()
    th.join(timeout=5)
    fake.stopping.clear()
    assert rc == 0, err
    lines = mcap_lines(str(path))
    assert lines[0]["key"] == "amr/amr1/config" and lines[0]["payload"]["geometry"]["n"] == 8
    states = [x for x in lines if x["key"] == "amr/amr1/state"]
    assert len(states) >= 20, err
    assert all(x["payload"]["state"] == "RUNNING" for x in states)
    seqs = [x["payload"]["seq"] for x in states]
    assert seqs == sorted(seqs)
    out_dir = tmp_path / "fig"
    rc, out, err = run(["plot", str(path), "--out", str(out_dir)])  # the build from the file's attachment
    assert rc == 0, err
    assert sorted(p.name for p in out_dir.iterdir()) == FIGURES
    assert all((out_dir / n).stat().st_size > 1000 for n in FIGURES)
    assert out.count("wrote ") == len(FIGURES)

    from mcap.reader import make_reader

    cut = tmp_path / "cut.mcap"  # a recorder killed with SIGKILL: its complete chunks, then a torn end
    with path.open("rb") as f:
        chunks = make_reader(f).get_summary().chunk_indexes
    end = max(c.chunk_start_offset + c.chunk_length for c in chunks)
    cut.write_bytes(path.read_bytes()[:end + 5])
    assert len([x for x in mcap_lines(str(cut)) if x["key"].endswith("/state")]) == len(states)
    rc, _, err = run(["plot", str(cut), "--out", str(tmp_path / "cut"), "--build", "paper-n8"])
    assert rc == 0, err
    assert (tmp_path / "cut" / "w.png").stat().st_size > 1000


def test_plot_of_a_binary_file_is_one_line(tmp_path):
    bad = tmp_path / "x.bin"
    bad.write_bytes(b"\xff\xfe\x00garbage")
    rc, _, err = run(["plot", str(bad), "--out", str(tmp_path / "o"), "--build", "paper-n8"])
    assert rc == 1 and len(err.strip().splitlines()) == 1 and "MCAP" in err
    assert json.dumps(err)  # one plain line
