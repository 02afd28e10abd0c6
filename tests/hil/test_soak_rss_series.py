"""The soak's RSS samples in the JSON (hil.results.soak.thin): a step at a trip and a steady slope tell apart."""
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
    assert growth_after_warmup(samples, warmup_s=120.0) == {"from_s": 120.0, "kb": 300}
    assert growth_after_warmup(samples[:2], warmup_s=120.0) == {"from_s": 0.0, "kb": 2000}  # shorter run: all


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
    assert out["received"] == 6 and out["lost"] == 2 and out["reordered"] == 1 and out["unparsed"] == 1
    assert (out["first_seq"], out["last_seq"], out["published"]) == (1, 7, 9)
