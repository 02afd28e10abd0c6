"""The soak's verdict: three criteria, each stated with its figures (pure: the run's metrics in, a verdict out).

  rss        every process's anonymous resident memory (RssAnon: heap, allocator arenas, stacks, Python's
             objects: where a leak shows) grew at most RSS_LIMIT_KB from its first sample at or after the
             warm-up (`warmup_s` wall seconds after the motion began) to its last; the VmRSS growth and its
             file-backed part (the libraries' pages, paged in as code first runs and again after the
             kernel evicted them) are given beside it, not judged; a run that ends before the warm-up is not
             judged on memory (`pass` None, said in `why`)
  trips      no trip out of RUNNING other than the host's (`host_stall`: a witness saw the host stall in
             the trip's window, hil.results.attribution); the host's trips are named, not counted
  telemetry  every telemetry document the daemon published from the first one received to its last was
             received by the operator's subscriber (seq numbers, hil.results.soak.TelemetryWatch); not
             judged without a subscriber (lock-step)

`pass` is True when no criterion failed (a criterion not judged does not fail the soak; `why` says it was
not judged)."""
from __future__ import annotations

from hil.results.attribution import HOST_STALL

RSS_LIMIT_KB = 1024  # 1 MB per process over the run after the warm-up
LISTED = 5  # trips spelled out in `why`


def rss_criterion(rss: dict | None, limit_kb: int = RSS_LIMIT_KB) -> dict:
    """`rss`: the metrics' {warmup_s, every_s, processes: {name: rss_summary}}."""
    if not rss or not rss.get("processes"):
        return {"pass": None, "limit_kb": limit_kb, "processes": {}, "why": "memory not sampled"}
    procs, grew, cold = {}, [], []
    for name, p in rss["processes"].items():
        aw = p.get("anon_after_warmup") or p.get("after_warmup") or {}
        vm, fb = p.get("after_warmup") or {}, p.get("file_after_warmup") or {}
        warm = bool(aw.get("warm"))
        row = {"growth_kb": aw.get("kb"), "from_s": aw.get("from_s"), "to_s": aw.get("to_s"),
               "slope_kb_per_min": aw.get("slope_kb_per_min"), "rss_growth_kb": vm.get("kb"),
               "file_growth_kb": fb.get("kb"), "restarts": p.get("restarts", 0),
               "pass": (aw.get("kb", 0) <= limit_kb) if warm else None}
        procs[name] = row
        if not warm:
            cold.append(name)
        elif not row["pass"]:
            grew.append(f"{name} +{row['growth_kb']} kB from {row['from_s']:g} s to {row['to_s']:g} s "
                        f"({row['slope_kb_per_min']:+.0f} kB/min; VmRSS {_kb(row['rss_growth_kb'])})")
    judged = [r["pass"] for r in procs.values() if r["pass"] is not None]
    ok = None if not judged else all(judged)
    warm_txt = f"after the warm-up ({rss.get('warmup_s', 0):g} s)"
    if grew:
        why = f"anonymous resident memory grew more than {limit_kb} kB {warm_txt}: " + "; ".join(grew)
    elif ok is None:
        why = f"memory not judged: the run ended before the warm-up ({rss.get('warmup_s', 0):g} s) was over"
    else:
        why = (f"anonymous resident memory {warm_txt} within {limit_kb} kB: "
               + ", ".join(f"{k} {r['growth_kb']:+d} kB (VmRSS {_kb(r['rss_growth_kb'])})"
                           for k, r in procs.items() if r["pass"] is not None))
    if cold and ok is not None:
        why += f" ({', '.join(cold)} not judged: sampled for less than the warm-up)"
    return {"pass": ok, "limit_kb": limit_kb, "warmup_s": rss.get("warmup_s"), "processes": procs, "why": why}


def _kb(v) -> str:
    return "?" if v is None else f"{int(v):+d} kB"


def trips_criterion(trips: list[dict]) -> dict:
    own = [t for t in trips if t.get("cause") != HOST_STALL]
    host = [t for t in trips if t.get("cause") == HOST_STALL]
    by: dict = {}
    for t in trips:
        by[t.get("cause", "?")] = by.get(t.get("cause", "?"), 0) + 1
    named = [{"t_s": t.get("t_s"), "reason": t.get("reason", ""), "witness": t.get("witness", []),
              "stall_ms": t.get("stall_ms")} for t in host]
    if own:
        why = (f"{len(own)} trip(s) not caused by the host: "
               + "; ".join(f"{t.get('cause')} at {t.get('t_s', 0):.1f} s ({t.get('reason', '')})" for t in own[:LISTED])
               + (f"; and {len(own) - LISTED} more" if len(own) > LISTED else ""))
    else:
        why = "no trip of the daemon's own"
    if host:
        why += (f"; {len(host)} host_stall trip(s) not counted: "
                + "; ".join(f"at {t['t_s']:.1f} s ({t['reason']}; seen by {', '.join(t['witness']) or '?'})"
                            for t in named[:LISTED]))
    return {"pass": not own, "judged": len(own), "host": len(host), "by_cause": by, "host_trips": named,
            "why": why}


def telemetry_criterion(tel: dict | None) -> dict:
    """`tel`: the metrics' telemetry counts (received, lost, published, ...)."""
    if not tel or tel.get("published") is None:
        return {"pass": None, "why": "telemetry not watched (lock-step: no subscriber)"}
    pub, first = int(tel["published"]), tel.get("first_seq")
    window = pub - (int(first) - 1) if first is not None else pub
    out = {"published": pub, "window": window, "received": int(tel.get("received", 0)), "lost": int(tel.get("lost", 0)),
           "before_first": int(tel.get("before_first", 0)), "coalesced": int(tel.get("coalesced", 0))}
    if first is None:
        out.update({"lost": pub, "pass": pub == 0, "why": f"no telemetry document received of {pub} published"})
        return out
    out["pass"] = out["lost"] == 0
    extra = (f"; {out['coalesced']} snapshot(s) coalesced by the daemon's publisher before numbering (never "
             f"published)" if out["coalesced"] else "")
    out["why"] = (f"telemetry: {out['received']} received of {window} published from seq {first} to {pub}, "
                  f"{out['lost']} lost{extra}")
    return out


def soak_verdict(m: dict, rss_limit_kb: int = RSS_LIMIT_KB) -> dict:
    """{pass, why, judged_trips, host_trips, criteria: {rss, trips, telemetry}} of a soak's metrics `m`."""
    crit = {"rss": rss_criterion(m.get("rss"), rss_limit_kb), "trips": trips_criterion(m.get("trips", [])),
            "telemetry": telemetry_criterion(m.get("telemetry"))}
    failed = [k for k, c in crit.items() if c["pass"] is False]
    return {"pass": not failed, "failed": failed, "judged_trips": crit["trips"]["judged"],
            "host_trips": crit["trips"]["host"], "criteria": crit,
            "why": "; ".join(crit[k]["why"] for k in failed) if failed else
            "; ".join(c["why"] for c in crit.values())}


def verdict_lines(v: dict) -> list[str]:
    """The verdict as text, one line per criterion."""
    word = {True: "PASS", False: "FAIL", None: "not judged"}
    return [f"soak verdict: {'PASS' if v['pass'] else 'FAIL'}"] + [
        f"  {k:<9} {word[c['pass']]}: {c['why']}" for k, c in v["criteria"].items()]
