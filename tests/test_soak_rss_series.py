"""The soak's RSS samples in the JSON (hil.soak.thin): a step at a trip and a steady slope tell apart."""
from __future__ import annotations


def test_soak_rss_series_is_thinned_keeping_the_first_and_last_sample():
    from hil.soak import thin

    samples = [(5.0 * i, 1000 + i) for i in range(121)]
    s = thin(samples, points=30)
    assert len(s) <= 31 and s[0] == [0.0, 1000] and s[-1] == [600.0, 1120]
    assert all(a[0] < b[0] for a, b in zip(s, s[1:]))
    assert thin([]) == [] and thin([(1.0, 5)]) == [[1.0, 5]]
