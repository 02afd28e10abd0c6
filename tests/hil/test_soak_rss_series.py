"""The soak's memory samples (hil.results.soak): kept in preallocated arrays, thinned in the JSON so that a
step at a trip and a steady slope tell apart, the growth judged after the warm-up; the operator's count of
the telemetry stream."""
from __future__ import annotations


def test_soak_rss_series_is_thinned_keeping_the_first_and_last_sample():
    from hil.results.soak import thin

    samples = [(5.0 * i, 1000 + i) for i in range(121)]
    s = thin(samples, points=30)
    assert len(s) <= 31 and s[0] == [0.0, 1000] and s[-1] == [600.0, 1120]
    assert all(a[0] < b[0] for a, b in zip(s, s[1:]))
    assert thin([]) == [] and thin([(1.0, 5)]) == [[1.0, 5]]


def test_soak_growth_after_warmup_starts_at_the_first_sample_past_the_warmup():
    from hil.results.soak import growth_after_warmup

    samples = [(0.0, 1000), (60.0, 3000), (120.0, 3100), (600.0, 3400)]
    g = growth_after_warmup(samples, warmup_s=120.0)
    assert (g["from_s"], g["to_s"], g["kb"], g["warm"]) == (120.0, 600.0, 300, True)
    assert abs(g["slope_kb_per_min"] - 300 / 8.0) < 1e-6  # two samples: the slope is theirs
    short = growth_after_warmup(samples[:2], warmup_s=120.0)  # shorter run: the whole series, not warm
    assert (short["from_s"], short["kb"], short["warm"]) == (0.0, 2000, False)


def test_soak_telemetry_watch_counts_missing_and_reordered_seq():
    import json
    from types import SimpleNamespace

    from hil.results.soak import TelemetryWatch

    class Session:
        def declare_subscriber(self, key, cb):
            self.key, self.cb = key, cb
            return SimpleNamespace(undeclare=lambda: None)

    def sample(seq):
        body = json.dumps({"v": 1, "seq": seq}).encode() if seq is not None else b"{"
        return SimpleNamespace(payload=SimpleNamespace(to_bytes=lambda: body))

    s = Session()
    w = TelemetryWatch(s, "r1")
    assert s.key == "amr/r1/state"
    for q in (1, 2, 3, 6, 5, 7, None):
        s.cb(sample(q))
    out = w.summary(published=9)
    # 4 and the tail 8, 9 never came (5 came late: reordered, its gap already counted)
    assert out["received"] == 6 and out["lost"] == 2 + 2 and out["reordered"] == 1 and out["unparsed"] == 1
    assert (out["first_seq"], out["last_seq"], out["published"], out["before_first"]) == (1, 7, 9, 0)
    assert w.summary()["lost"] == 2  # without the daemon's count: the gaps only


def test_rss_series_is_preallocated_and_bounded_keeping_the_ends():
    from hil.results.soak import RssSeries

    s = RssSeries(capacity=16)
    buf = s._a
    for i in range(100):
        s.add(5.0 * i, 1000 + i, pid=7)
    rows = s.samples()
    assert s._a is buf and buf.shape == (16, RssSeries.COLS)  # the array allocated at the start, never replaced
    assert len(rows) <= 17 and rows[0] == (0.0, 1000) and rows[-1] == (495.0, 1099)
    assert all(a[0] < b[0] for a, b in zip(rows, rows[1:]))
    assert set(s.pids()) == {7}


def test_rss_summary_judges_a_restarted_process_from_its_restart():
    from hil.results.soak import RssSeries, rss_summary

    s = RssSeries()
    for i in range(10):  # pid 1 until 45 s, then the worker restarted as pid 2 with its own baseline
        s.add(10.0 * i, (5000 + 100 * i) if i < 5 else (9000 + i), pid=1 if i < 5 else 2)
    r = rss_summary(s, warmup_s=20.0)
    assert r["restarts"] == 1 and r["after_warmup"]["from_s"] == 50.0 and r["after_warmup"]["kb"] == 4


def test_a_recoverys_replies_are_kept_once_each_with_a_count():
    from hil.results.soak import distinct

    refused = {"v": 1, "ok": False, "error": "start refused: faults: can_tx_rate"}
    got = distinct([{"v": 1, "ok": True, "result": {"state": "IDLE"}}] + [dict(refused) for _ in range(40)])
    assert got == [{"reply": "ok: IDLE", "times": 1},
                   {"reply": "error: start refused: faults: can_tx_rate", "times": 40}]
    again = distinct([dict(refused)])
    assert again[0]["reply"] is got[1]["reply"]  # one string for every recovery that met it
