"""Docs and behaviour that agree: `amrd run` has no `-c` and takes --zenoh-config, `status` groups
node faults and prints figures without exponents, a query that ends early does not claim the timeout,
the lock-step HIL report has no lateness figure and the real-time one writes µs."""
import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from amrd.ctl.status import status_summary
from amrd.ctl.faults import group_faults, node_ranges
from amrd.io.zenoh.config import free_port

ROOT = Path(__file__).resolve().parents[2]
AMRCTL = [sys.executable, "-c", "import sys; from amrd.ctl.main import main; sys.exit(main())"]
AMRD = [sys.executable, "-c", "import sys; from amrd.cli.main import main; sys.exit(main())"]


def test_status_groups_the_16_fault_names_of_8_silent_nodes():
    names = [f"node{k}_{w}" for k in range(1, 9) for w in ("heartbeat", "feedback")]
    assert group_faults(names) == ["node1-8: heartbeat, feedback"]
    rows = "\n".join(status_summary({"state": "IDLE", "faults": names}))
    assert "node1-8: heartbeat, feedback" in rows and "node2_heartbeat" not in rows


def test_fault_groups_keep_other_names_and_distinct_node_sets():
    names = ["can_bus_off", "node1_estop", "node2_estop", "node3_feedback", "node5_estop", "node4_feedback"]
    assert group_faults(names) == ["can_bus_off", "node1-2,5: estop", "node3-4: feedback"]
    assert group_faults([]) == []
    assert node_ranges([7, 1, 2, 3, 5, 8]) == "1-3,5,7-8"


def test_status_summary_prints_figures_without_exponents():
    r = {"state": "RUNNING", "faults": [], "uptime_s": 103700.25,
         "timing": {"lateness_us": {"p50": 113.1, "p99": 21420.0, "max": 110100.0}},
         "selection": {"count": 3, "last_ms": 7.703508999838959}}
    out = "\n".join(status_summary(r))
    assert "e+0" not in out
    assert "113/21420/110100" in out and "uptime_s   103700" in out and "last_ms 7.704" in out


def test_docs_describe_the_status_summary_not_yaml():
    doc = (ROOT / "docs/amrctl.md").read_text()
    row = next(ln for ln in doc.splitlines() if ln.startswith("| `status [--json]`"))
    assert "YAML" not in row and "summary" in row


def test_peer_query_that_ends_early_does_not_claim_the_timeout():
    port = free_port()
    t0 = time.monotonic()
    r = subprocess.run(AMRCTL + ["-m", "peer", "-e", f"tcp/127.0.0.1:{port}", "--no-multicast-scouting",
                                 "--timeout", "5", "status"], capture_output=True, text=True, timeout=60)
    took = time.monotonic() - t0
    assert r.returncode == 3, r.stderr
    assert len(r.stderr.strip().splitlines()) == 1
    if took < 4.0:  # zenoh knew at once that nothing serves the key
        assert "within 5 s" not in r.stderr and "the query ended after" in r.stderr and "before the 5 s timeout" in r.stderr
    assert "is amrd running" in r.stderr


def test_amrd_run_has_no_short_c_and_names_the_long_flags():
    r = subprocess.run(AMRD + ["run", "-c", "paper-n8"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2
    assert "-c is not a flag of amrd run" in r.stderr and "--config" in r.stderr and "--zenoh-config" in r.stderr
    assert "Traceback" not in r.stderr


def test_amrd_run_zenoh_config_sets_the_config_file(tmp_path):
    missing = tmp_path / "nowhere.json5"
    r = subprocess.run(AMRD + ["run", "--config", "paper-n8", "--can-interface", "virtual", "--zenoh-config",
                               str(missing), "--max-seconds", "0.5"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2
    assert "zenoh.config_file" in r.stderr and "nowhere.json5" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1


def _fake_run(clock, lateness_s):
    values = np.asarray(lateness_s, dtype=float)
    daemon = SimpleNamespace(loop=SimpleNamespace(lateness=SimpleNamespace(values=lambda: values)))
    return SimpleNamespace(daemon=daemon, o=SimpleNamespace(clock=clock), sc=SimpleNamespace(name="paper"),
                           build=SimpleNamespace(rate_hz=100.0),
                           metrics={"cyclictest_us": {"p50": 90.0, "p99": 4000.0, "max": 70000.0}})


def test_lockstep_report_has_no_lateness_figure(tmp_path):
    pytest.importorskip("matplotlib")
    from hil.results.report import lateness_histogram

    assert lateness_histogram(_fake_run("lockstep", [0.0] * 50), tmp_path / "l.png") is None
    assert not (tmp_path / "l.png").exists()


def test_realtime_lateness_figure_writes_microseconds(tmp_path, monkeypatch):
    pytest.importorskip("matplotlib")
    import matplotlib.pyplot as plt

    from hil.results.report import lateness_histogram

    figs = []
    real_close = plt.close
    monkeypatch.setattr(plt, "close", lambda fig=None: (figs.append(fig), real_close(fig)))
    p = lateness_histogram(_fake_run("realtime", np.linspace(1e-5, 5e-3, 200)), tmp_path / "l.png")
    assert p is not None and p.stat().st_size > 5000
    ax = figs[0].axes[0]
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert "[µs]" in ax.get_xlabel() and all(" us" not in s for s in labels)
    assert any(s.endswith("µs") and "cyclictest p99" in s for s in labels)
