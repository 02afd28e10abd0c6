"""The bench's verdict and its text: `checks(doc)` judges the figures against TARGETS, `print_report(doc)`
prints them (the --json document holds the same figures)."""
from __future__ import annotations

from amrd.bench.common import TARGETS
from amrd.bench.loop import LOOP_PRIORITY
from amrd.bench.robot import print_robot


def _pf(ok) -> str:
    return "PASS" if ok else "FAIL"


def _seq_line(name: str, c: dict, pct: bool) -> str:
    """One sequential check: the verdict, the estimate, its interval and the pairs it was decided on."""
    fmt = (lambda v: "-" if v is None else f"{100 * v:+.0f} %") if pct else (lambda v: "-" if v is None else f"{v:.2f}")
    return (f"{name} {fmt(c['estimate'])}, {100 * c['level']:.0f} % CI [{fmt(c['lo'])}, {fmt(c['hi'])}] on "
            f"{c['pairs']} pairs (threshold {fmt(c['threshold'])}) [{c['verdict']}]")


def checks(doc: dict) -> dict:
    """{check: "PASS" | "FAIL" | "UNDECIDED"} for the parts that ran; the loop checks are the sequential
    rule's verdicts (bench/sequential.py)."""
    checks = {}
    if "tick_us" in doc:
        s, tk, bm = doc["select_ms"], doc["tick_us"], doc["beam"]
        checks = {
            "select_ms.full median <= 50": s["full"]["median"] <= TARGETS["select_full_ms"],
            "select_agreement >= 0.95": s["agreement"]["fraction"] >= TARGETS["select_agreement"],
            "tick_us.n8.p99 <= 150": tk["n8"]["p99"] <= TARGETS["tick_p99_us_n8"],
            "tick_us n16/n8 p99 <= 2.5": tk["ratio_n16_n8"]["p99"] <= TARGETS["tick_ratio_n16_n8"],
            "daemon_tick_us.p50 < 500": doc["daemon_tick_us"]["p50"] < TARGETS["daemon_tick_p50_us"],
            "beam median <= 100 ms (n10, n12, n16)": all(bm[k]["beam_ms_median"] <= TARGETS["beam_ms"] for k in bm),
            "beam J gap <= 2 % (n10, n12)": all(bm[k].get("gap_max", 0.0) <= TARGETS["beam_gap"] for k in bm),
        }
    out = {k: _pf(v) for k, v in checks.items()}
    out.update(robot_checks(doc))
    lp = doc["loop"]
    if "skipped" not in lp:
        for hz in (100, 500):
            s_ = lp[f"{hz}hz"]
            sq = s_["sequential"]["checks"]
            out[f"loop {hz} Hz active p99 <= 1.5x cyclictest (median per-run ratio, 90 % bootstrap CI)"] = (
                sq["vs_cyclictest"]["verdict"])
            out[f"loop {hz} Hz selection moves the loop's p99 < +10 % (in-run: each active run's p99 against its "
                f"ticks away from the selection's work, median over runs, 90 % bootstrap CI)"] = (
                sq["selection_in_run"]["verdict"])
            out[f"loop {hz} Hz placement (control SCHED_FIFO {LOOP_PRIORITY} cpu 0, worker SCHED_OTHER nice 10 cpu 1)"] = (
                _pf(s_["placement_ok"]))
    return out


def robot_checks(doc: dict) -> dict:
    out = {}
    rb = doc.get("robot", {})
    for name, r in rb.get("rows", {}).items():
        t = r.get("targets")
        if t is None:
            continue
        out[f"robot {name} whole tick p99 <= {100 * t['tick_p99_share_max']:.0f} % of the period"] = _pf(t["tick_p99_ok"])
        out[f"robot {name} periods missed <= 0.1 %"] = _pf(t["missed_ok"])
    return out


def print_report(doc: dict) -> None:
    print(f"amrd bench ({'quick, ' if doc['quick'] else ''}1 thread, pinned to cpu {doc['cpu']}; medians over repeated runs)")
    if "tick_us" in doc:
        _print_tick(doc)
        _print_selection(doc["select_ms"], doc["beam"])
    _print_loop(doc["loop"])
    _print_pose_to_can(doc["pose_to_can_us"])
    if "robot" in doc:
        print_robot(doc["robot"])
    for k, v in doc["checks"].items():
        print(f"  [{v}] {k}")
    print(f"  ({doc['elapsed_s']:.0f} s)")


def _print_tick(doc: dict) -> None:
    """The control step's and the daemon tick's figures, and what a fresh process pays for the kernel."""
    tk = doc["tick_us"]
    for n in (4, 8, 12, 16):
        print(f"  tick_us n{n:<2d}          p50 {tk[f'n{n}']['p50']:8.1f}   p99 {tk[f'n{n}']['p99']:8.1f}")
    print(f"  tick ratio n16/n8     p50 {tk['ratio_n16_n8']['p50']:8.2f}   p99 {tk['ratio_n16_n8']['p99']:8.2f}   (target p99 <= 2.5)")
    print(f"  tick_us n8 p99 target <= 150; control step: {tk['kernel']}")
    rn = tk["ratio_numpy_kernel_n8"]
    print(f"  tick_us n8 numpy path p50 {tk['n8_numpy']['p50']:8.1f}   p99 {tk['n8_numpy']['p99']:8.1f}   "
          f"(numpy / {tk['kernel']}: p50 {rn['p50']:.1f}x, p99 {rn['p99']:.1f}x)")
    kc = doc["kernel_cost"]
    if "error" in kc:
        print(f"  kernel cost: {kc['error']}")
    else:
        print(f"  kernel cost (fresh process, import amrd.control.step, cache warm): numba {kc['numba']['import_s']:.2f} s, "
              f"RSS {kc['numba']['rss_mb']:.0f} MB; numpy {kc['numpy']['import_s']:.2f} s, RSS {kc['numpy']['rss_mb']:.0f} MB")
    dt = doc["daemon_tick_us"]
    print(f"  daemon_tick_us n8     p50 {dt['p50']:8.1f}   p99 {dt['p99']:8.1f}   (whole tick with CAN I/O on the virtual bus "
          f"vs the reference nodes, lock-step, {dt['ticks']} ticks, {dt['mode_switches']} mode switches; target p50 < 500)")
    rx = doc.get("rx_us_per_frame")
    if rx:
        print_rx(rx)
    tx = doc.get("tx_us_per_tick")
    if tx:
        print_tx(tx)
    sw = doc.get("selection_wire_us")
    if sw:
        print_selwire(sw)


def print_rx(rx: dict) -> None:
    """`rx_us_per_frame` (amrd.bench.rx.bench_rx): per frame, python-can's recv -> the fast reader one recvmsg a
    frame, and the batched reader (one recvmmsg for the frames waiting) as a share of the latter."""
    for k, r in rx.items():
        t, d = r["take"], r["drain"]
        line = (f"  rx_us_per_frame {k:7s} take {t['recv']:5.2f} -> {t['fast']:5.2f} ({t['ratio']:.2f})   drain "
                f"{d['recv']:5.2f} -> {d['fast']:5.2f} ({d['ratio']:.2f})")
        if "batched" in t:
            line += (f"   batched take {t['batched']:5.2f} ({t['batch_ratio']:.2f}) drain {d['batched']:5.2f} "
                     f"({d['batch_ratio']:.2f})")
        print(line + f"   (SocketCAN: python-can recv -> fast reader [batched: x of fast], {r['frames']} frames a tick)")


def print_tx(tx: dict) -> None:
    """`tx_us_per_tick` (amrd.bench.tx.bench_tx): CanSender.write's CPU a tick, frame by frame -> batched."""
    for k, r in tx.items():
        print(f"  tx_us_per_tick  {k:9s} {r['per_frame']:6.2f} -> {r['batched']:6.2f} ({r['ratio']:.2f})   (CanSender.write "
              f"CPU, {r['frames']} classic frames: one send each -> one call)")


def print_selwire(sw: dict) -> None:
    """`selection_wire_us` (amrd.bench.selwire.bench_selwire): the loop thread's CPU for the selection worker's
    request (send) and result (recv), pickled Connection -> selwire records, warm and after 10 ms of sleep."""
    by = sw["bytes"]
    for msg, what in (("send", f"request {by['request_pickled']} -> {by['request_record']} B"),
                      ("recv", f"result {by['result_pickled']} -> {by['result_record']} B")):
        w, c = sw[msg]["warm"], sw[msg]["cold"]
        print(f"  selection_wire_us {msg} warm {w['before']:6.1f} -> {w['after']:6.1f} ({w['ratio']:.2f}; bytes alone "
              f"{w['bytes_only']:.1f})   cold {c['before']:6.1f} -> {c['after']:6.1f} ({c['ratio']:.2f}; bytes alone "
              f"{c['bytes_only']:.1f})   (pickled Connection -> selwire record, {what}, {sw['samples']} samples a way)")


def _print_selection(s: dict, bm: dict) -> None:
    """Mode selection: its time on both tables, agreement with the fine reference, the beam search."""
    print(f"  select_ms reduced     median {s['reduced']['median']:7.2f}  ({s['reduced']['n_modes']} modes)")
    print(f"  select_ms full        median {s['full']['median']:7.2f}  ({s['full']['n_modes']} modes, prediction dt "
          f"{s['prediction_dt_s']} s {s['integrator']}; target <= 50)   full/reduced {s['ratio_full_reduced']:.1f}x")
    a = s["agreement"]
    for c in ("smooth", "previous"):
        if c in a:
            r = a[c]
            print(f"  select_agreement {c:8s} {r['fraction']:.3f} on {r['states']} states vs the dt = 10 ms reference"
                  f"{' (judged, target >= 0.95)' if c == a['judged'] else ' (reported)'}; near-tie <= 0.1 %: "
                  f"{r['near_tie_fraction']:.3f}; vs stability checked every 10 ms: {r['dense_check_fraction']}; "
                  f"regret max {r['regret_max']:.2e}")
    print(f"                        reference {a['reference']} {a['reference_ms_median']:.0f} ms median")
    for k, r in bm.items():
        g = f"gap max {100 * r['gap_max']:.3f} %, optimum found {r['optimum_found']:.2f}, exhaustive {r['exhaustive_ms_median']:.0f} ms" if "gap_max" in r else "exhaustive not run"
        print(f"  beam {k:4s} {r['n_modes']:6d} modes  median {r['beam_ms_median']:6.1f} ms (max {r['beam_ms_max']:.0f}), "
              f"{r['evaluated_median']:.0f} evaluated; {g}")


def _f0(v, d=0) -> str:
    return "-" if v is None else f"{v:.{d}f}"


def _pct(v) -> str:
    return "-" if v is None else f"{100 * v:+.0f} %"


def _print_loop(lp: dict) -> None:
    """The fixed-rate loop against cyclictest, per rate, then where its threads ran."""
    if "skipped" in lp:
        print(f"  loop: skipped ({lp['skipped']})")
        return
    m = lp["method"]
    print(f"  loop: {m['pairs']} inactive/active pairs per rate (added until both checks' bootstrap intervals are "
          f"on one side of their thresholds), ABBA order, {m['seconds_per_run']} s per run after a "
          f"left-out start-up second; per run the loop's p99 lateness and cyclictest's p99 (SCHED_FIFO "
          f"{m['priority']}, same period) over the same window")
    for hz in (100, 500):
        _print_loop_rate(hz, lp[f"{hz}hz"], lp.get("method", {}).get("can_protocol", {}).get(f"{hz}hz"))
    pl = lp["500hz"]["runs"][-1]["placement"]
    ct_ = pl["control_thread"][0] if pl["control_thread"] else {}
    wk = pl["worker"]
    print(f"  loop placement (/proc, while RUNNING): control thread {ct_.get('policy')} {ct_.get('rt_priority')} "
          f"cpus {ct_.get('cpus_allowed')}; worker {len(wk)} thread(s) "
          f"{sorted({(t['policy'], t['nice'], t['cpus_allowed']) for t in wk})}; "
          f"all runs as built: {lp['100hz']['placement_ok'] and lp['500hz']['placement_ok']}; "
          f"cyclictest on cpu {lp['500hz']['runs'][-1]['cyclictest_cpu']}")
    print(f"  loop realtime knobs: {lp['500hz']['runs'][-1]['realtime']}")
    for fr in lp.get("failed_runs", []):
        print(f"  loop run repeated: {fr['hz']} Hz {'active' if fr['active'] else 'inactive'}: {fr['error']}")


def _print_loop_rate(hz: int, s_: dict, proto) -> None:
    """One rate's runs: per condition, the sequential checks, the in-run and load figures."""
    for cond in ("inactive", "active"):
        c = s_[cond]
        lo, cy, ra = c["loop_p99_us"], c["cyclictest_p99_us"], c["ratio"]
        print(f"  loop {hz}hz_{cond:8s} {'/'.join(c['states'])}: loop p99 median {_f0(lo['median'])} us "
              f"[{_f0(lo['min'])}..{_f0(lo['max'])}], cyclictest p99 median {_f0(cy['median'])} us "
              f"[{_f0(cy['min'])}..{_f0(cy['max'])}], ratio median {_f0(ra['median'], 2)} "
              f"[{_f0(ra['min'], 2)}..{_f0(ra['max'], 2)}] over {c['runs']} runs; overruns {c['overruns']}/{c['ticks']}, "
              f"selections {c['selections']}, t_k without a result {c['selection_late']}")
    ch, raw, pc = s_["selection_change"], s_["raw_p99_change"], s_["paired_change"]
    sq = s_["sequential"]["checks"]
    print(f"  loop {hz}hz {s_['pairs_run']} pairs run"
          + (f" (CAN {'FD, protocol 2' if proto == 2 else 'classic, protocol 1'})" if proto else "") + "; "
          + _seq_line("active p99 / cyclictest p99 (median per-run ratio)", sq["vs_cyclictest"], False))
    ir = s_.get("in_run")
    if ir:
        icg = ir["change"]
        print(f"  loop {hz}hz in-run: {ir['ticks_in_selection']} ticks woke while the worker computed or around "
              f"the hand-over (median {ir['worker_ms_median']:.1f} ms per selection, {ir['runs']} active runs); "
              f"{ir['exceed']} of them ({100 * ir['exceed_fraction']:.1f} %) later than the other ticks' p99 "
              f"(about 1 % if selection does not disturb the loop); p50 in/out median "
              f"{ir['p50_in_over_out']['median']:.2f}; with those ticks the run's p99 changes by "
              f"{_pct(icg['median'])} [{_pct(icg['min'])}..{_pct(icg['max'])}] (median [min..max] over runs)")
        print(f"  loop {hz}hz " + _seq_line("selection moves the loop's p99 (in-run, median over active runs)",
                                             sq["selection_in_run"], True))
    ld = s_.get("load")
    if ld:
        lo_, cy_ = ld["loop"], ld["cyclictest"]
        print(f"  loop {hz}hz load run: {ld['selections']} back-to-back selections in random {ld['blocks_s']} s blocks "
              f"(worker placement) vs idle blocks, one run: loop p99 loaded {_f0(lo_['on']['p99'])} / idle "
              f"{_f0(lo_['off']['p99'])} us ({_pct(lo_['p99_change'])}); cyclictest p99 loaded {_f0(cy_['on']['p99'])} / "
              f"idle {_f0(cy_['off']['p99'])} us ({_pct(cy_['p99_change'])}) (reported)")
    rep = s_["sequential"].get("reported", {}).get("selection_change")
    if rep:
        print(f"  loop {hz}hz " + _seq_line("between runs, selection moves p99/cyclictest (median ratio active vs "
                                             "inactive runs; reported, not judged: the runs' spread)", rep, True)
              + f"; over all {s_['pairs_run']} pairs {_pct(ch)}; raw median loop p99 {_pct(raw)}; paired changes "
              f"median {_pct(pc['median'])} [{_pct(pc['min'])}..{_pct(pc['max'])}], active worse in "
              f"{s_['pairs_active_worse']} pairs")


def _print_pose_to_can(pc: dict) -> None:
    if "skipped" in pc:
        print(f"  pose_to_can_us: skipped ({pc['skipped']})")
    else:
        for k, r in pc.items():
            print(f"  pose_to_can_us {k:16s} p50 {r['p50']:8.0f}   p99 {r['p99']:8.0f}   (n {r['n']}; zenoh loopback pose at "
                  f"100 Hz -> virtual CAN; includes the wait for the next tick)")
