"""The soak's verdict (hil.results.soak_verdict) on synthetic runs: a steady leak after the warm-up fails the
memory criterion and names the process, a step inside the warm-up does not; a host_stall trip is named and
not counted, the daemon's own is; a telemetry document lost fails the telemetry criterion."""
from hil.results.soak import RssSeries, rss_summary
from hil.results.soak_verdict import RSS_LIMIT_KB, soak_verdict, verdict_lines

HOST = {"cause": "host_stall", "t_s": 3.0, "reason": "loop stalled 140 ms", "witness": ["cyclictest"],
        "stall_ms": 180.0}
OWN = {"cause": "pose_stale", "t_s": 7.0, "reason": "pose stale: 0.21 s", "witness": [], "stall_ms": 0.0}
TEL_OK = {"received": 1000, "lost": 0, "published": 1000, "first_seq": 1, "before_first": 0, "coalesced": 3}


def rss(kb_at, minutes=10.0, every_s=5.0, warmup_s=120.0, file_at=None) -> dict:
    """{processes: {name: rss_summary}} from anonymous kB as a function of t for each process (and the
    file-backed kB, `file_at`, 20 MB flat unless given)."""
    procs = {}
    for name, f in kb_at.items():
        s = RssSeries()
        t = 0.0
        while t <= minutes * 60.0:
            anon, fb = int(f(t)), int((file_at or (lambda t: 20_000))(t))
            s.add(t, {"rss": anon + fb, "anon": anon, "file": fb}, 1)
            t += every_s
        procs[name] = rss_summary(s, warmup_s)
    return {"every_s": every_s, "warmup_s": warmup_s, "processes": procs}


def flat(t):
    return 180_000 + (3000 if t > 30 else 0)  # a step inside the warm-up (imports, arenas): not judged


def leak(t):
    return 180_000 + 5.0 * t  # 5 kB/s: 2.4 MB after a 2-minute warm-up of a 10-minute run


def test_a_leak_after_the_warmup_fails_and_names_the_process():
    v = soak_verdict({"rss": rss({"daemon": leak, "nodes": flat, "mocap": flat}), "trips": [], "telemetry": TEL_OK})
    r = v["criteria"]["rss"]
    assert not v["pass"] and v["failed"] == ["rss"] and r["pass"] is False
    assert r["processes"]["daemon"]["pass"] is False and r["processes"]["daemon"]["growth_kb"] > RSS_LIMIT_KB
    assert abs(r["processes"]["daemon"]["slope_kb_per_min"] - 300.0) < 1.0
    assert r["processes"]["nodes"]["pass"] and r["processes"]["nodes"]["growth_kb"] == 0
    assert "daemon +" in v["why"] and "nodes" not in v["why"]


def test_a_step_in_the_warmup_and_a_clean_run_pass_with_every_criterion_stated():
    v = soak_verdict({"rss": rss({"daemon": flat, "nodes": flat}), "trips": [HOST], "telemetry": TEL_OK})
    assert v["pass"] and v["failed"] == []
    c = v["criteria"]
    assert c["rss"]["pass"] and c["rss"]["warmup_s"] == 120.0
    assert c["trips"]["pass"] and c["trips"]["host"] == 1 and c["trips"]["host_trips"][0]["t_s"] == 3.0
    assert c["telemetry"]["pass"] and c["telemetry"]["lost"] == 0 and c["telemetry"]["coalesced"] == 3
    text = "\n".join(verdict_lines(v))
    assert "rss" in text and "host_stall trip(s) not counted: at 3.0 s" in text and "0 lost" in text


def test_a_trip_of_the_daemons_own_fails_the_host_stall_one_is_named_not_counted():
    v = soak_verdict({"trips": [HOST, OWN, HOST]})
    t = v["criteria"]["trips"]
    assert not v["pass"] and v["failed"] == ["trips"] and v["judged_trips"] == 1 and v["host_trips"] == 2
    assert t["by_cause"] == {"host_stall": 2, "pose_stale": 1}
    assert "pose_stale at 7.0 s" in v["why"] and "2 host_stall trip(s) not counted" in v["why"]
    assert v["criteria"]["rss"]["pass"] is None and v["criteria"]["telemetry"]["pass"] is None  # not measured


def test_lost_telemetry_fails_the_telemetry_criterion():
    tel = {**TEL_OK, "received": 997, "lost": 3, "first_seq": 11, "before_first": 10}
    v = soak_verdict({"trips": [], "telemetry": tel})
    c = v["criteria"]["telemetry"]
    assert not v["pass"] and v["failed"] == ["telemetry"]
    assert (c["published"], c["window"], c["received"], c["lost"]) == (1000, 990, 997, 3)
    assert "3 lost" in v["why"]
    none = soak_verdict({"trips": [], "telemetry": {"received": 0, "lost": 0, "published": 50, "first_seq": None}})
    assert not none["pass"] and none["criteria"]["telemetry"]["lost"] == 50


def test_a_run_shorter_than_the_warmup_is_not_judged_on_memory():
    v = soak_verdict({"rss": rss({"daemon": leak}, minutes=1.5), "trips": [], "telemetry": TEL_OK})
    assert v["pass"] and v["criteria"]["rss"]["pass"] is None and "not judged" in v["criteria"]["rss"]["why"]


def test_library_pages_paged_in_again_show_in_vmrss_beside_the_judged_anonymous_memory():
    def paged_in(t):  # the kernel evicted 4 MB of a library's code under pressure; it came back at 400 s
        return 20_000 + (4_000 if t >= 400 else 0)

    v = soak_verdict({"rss": rss({"daemon": flat}, file_at=paged_in), "trips": [], "telemetry": TEL_OK})
    d = v["criteria"]["rss"]["processes"]["daemon"]
    assert v["pass"] and d["growth_kb"] == 0 and d["rss_growth_kb"] == 4000 and d["file_growth_kb"] == 4000
    assert "daemon +0 kB (VmRSS +4000 kB)" in v["criteria"]["rss"]["why"]
