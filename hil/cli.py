"""`amr-hil`: run the unchanged daemon against the HIL plant.

  amr-hil run   [--scenario NAME|FILE] [--build NAME|FILE] [--bus virtual|socketcan:CHANNEL]
                [--clock lockstep|realtime] [--nodes thread|process] [--duration S] [--report DIR] [--json] [--seed N]
                [--controller smooth|previous] [--can-fd] [--miswire SPEC [--commissioned]] [--can-trace FILE]
  amr-hil run --serve [--listen tcp/127.0.0.1:PORT] [--duration S] [--scenario ...]
                                    the simulated robot waits for an operator (amrctl), real time
  amr-hil soak  [--minutes N] [--scenario ...] [--bus ...] [--nodes thread|process] [--json]
  amr-hil commission [--build NAME|FILE] [--miswire SPEC] [--no-pose] [--plant xm430|ideal] [--json]
                                    amrctl's commissioning against a (mis)wired simulated robot
  amr-hil fleet [--robots N] [--scenario ...] [--duration S] [--rate HZ] [--one-process] [--router ENDPOINT]
                [--router-outage T:D] [--json]
                                    N robots (a process each) behind one zenoh router on loopback (docs/fleet.md)
  amr-hil list                      shipped scenarios and builds
  amr-hil check FILE|NAME           validate a scenario file
  amr-hil stepper ...               (internal) the daemon in its own process, stepped over stdin/stdout
                                    (cross-process lock-step, used by the vcan tests)

Exit status: 0 ok; 1 the run's `expect` criteria failed, or the soak's verdict failed (memory growth after
the warm-up, trips not caused by the host, lost telemetry: hil/results/soak_verdict.py); 2 usage /
configuration error; 3 run error.
"""
from __future__ import annotations

import argparse
import json
import math
import sys

from amrd.jsonsafe import json_safe
from amrd.pipes import quiet_pipe


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="amr-hil", description="HIL: the amrd daemon against a pymunk plant, "
                                "virtual segment nodes on CAN and a mocap emulator on zenoh (loopback only).")
    from amrd.version import VersionAction

    p.add_argument("--version", action=VersionAction, prog="amr-hil")
    sub = p.add_subparsers(dest="cmd", required=True)

    def common(q):
        q.add_argument("--scenario", default="paper", help="shipped scenario name or YAML file (default: paper)")
        q.add_argument("--build", default=None, help="override the scenario's robot build (name or file)")
        q.add_argument("--bus", default="virtual", help="virtual (python-can, in process) or socketcan:CHANNEL")
        q.add_argument("--seed", type=int, default=None, help="seed of the mocap noise / frame loss (default: scenario's)")
        q.add_argument("--controller", choices=("smooth", "previous"), default=None)
        q.add_argument("--can-fd", action="store_true",
                       help="CAN FD, protocol 2 (the build's can.fd: true): daemon and virtual nodes")
        q.add_argument("--json", action="store_true", help="print the metrics as one JSON object on stdout")

    r = sub.add_parser("run", help="one run of a scenario")
    common(r)
    r.add_argument("--clock", choices=("lockstep", "realtime"), default=None,
                   help="lockstep (default) or realtime (--serve: realtime)")
    r.add_argument("--duration", type=float, default=None,
                   help="seconds of motion (default: the scenario's; --serve: seconds served, default until Ctrl-C)")
    r.add_argument("--serve", action="store_true",
                   help="a live robot for amrctl: real time, the daemon listens on --listen and waits in IDLE for "
                        "an operator's trajectory/start/stop/estop/reset (docs/hil.md, 'The HIL as a live robot')")
    r.add_argument("--listen", default=None, metavar="ENDPOINT",
                   help="--serve: the daemon's zenoh endpoint, loopback only (default tcp/127.0.0.1:7447)")
    nodes_arg(r)
    r.add_argument("--report", default=None, metavar="DIR", help="write figures, metrics JSON and an MCAP recording into DIR")
    r.add_argument("--can-trace", default=None, metavar="FILE",
                   help="write every frame the daemon sends and receives to FILE (format by suffix: .log candump, "
                        "for `python -m cantools decode firmware_protocol/amr.dbc < FILE`; .asc, .blf, .csv, .trc); "
                        "channels named as in the build (can0, can.buses' channels)")
    r.add_argument("--miswire", default="", metavar="SPEC",
                   help="the robot wired differently from its build file, as for `amr-hil commission` (e.g. "
                        "swap:2/3,invert:4,offset:5/0.05,wheel:6); the daemon runs the build as given")
    r.add_argument("--commissioned", action="store_true",
                   help="with --miswire: commission the miswired robot first (amrctl's procedure, lock-step) and "
                        "run the daemon with the calibration it measured, as after `amrctl commission --write`")
    r.add_argument("--compare", action="store_true",
                   help="also run the other controller and a grounded baseline (no axis ever lifted) on the "
                        "same scenario and seed; print all three with the avoidance gain over the baseline, the jump "
                        "ratio at the switching ticks and a verdict (docs/metrics.md) and, with --report, overlay the "
                        "two controllers' joint rates (the paper's smooth-vs-previous comparison)")
    s = sub.add_parser("soak", help="real-time run looping the scenario (obstacle passes repeatedly)")
    common(s)
    s.add_argument("--minutes", type=float, default=10.0)
    s.add_argument("--clock", choices=("lockstep", "realtime"), default="realtime")
    nodes_arg(s)
    s.add_argument("--warmup", type=float, default=120.0, metavar="S",
                   help="the memory growth of every process is judged from its first sample this many seconds "
                        "after the motion began (default 120; docs/reliability.md, Soak)")
    s.add_argument("--rss-every", type=float, default=5.0, metavar="S",
                   help="seconds between two memory samples of every process (default 5)")
    s.add_argument("--trace-memory", nargs="?", const="all", default="", choices=("all", "daemon", "nodes"),
                   help="debug: tracemalloc in the daemon's and the nodes' processes (or only the one named: "
                        "`nodes` leaves the daemon's timing alone); the JSON's `memtrace` lists the allocation "
                        "sites that grew after the warm-up (slows the traced process: not for judging trips)")
    from hil.studies.fleet_cli import add_parser as add_fleet

    add_fleet(sub)
    sub.add_parser("list", help="shipped scenarios and builds")
    c = sub.add_parser("check", help="validate a scenario")
    c.add_argument("scenario")
    cm = sub.add_parser("commission", help="amrctl's commissioning procedure against a (mis)wired simulated robot")
    cm.add_argument("--build", default="paper-n8", help="robot build (name or file; default paper-n8)")
    cm.add_argument("--miswire", default="", metavar="SPEC",
                    help="bring-up faults, e.g. swap:2/3,invert:4,offset:5/0.05,wheel:6,slow_pitch:7/0.3,missing:8,"
                         "version:8/2 (segments 1..n; hil/world/miswire.py)")
    cm.add_argument("--no-pose", action="store_true", help="commission without the pose stream")
    cm.add_argument("--plant", default="xm430", choices=("xm430", "ideal"),
                    help="the plant's preset (hil/world/plant_params.py): xm430 catalogue actuators with their gear "
                         "play (default), ideal the ideal servos")
    cm.add_argument("--json", action="store_true", help="print the report as one JSON object")
    return p


def _stepper_parser() -> argparse.ArgumentParser:
    """`amr-hil stepper`: internal (hil/procs/stepper.py starts it), so not among the commands --help lists."""
    st = argparse.ArgumentParser(prog="amr-hil stepper", description="the daemon in its own process, stepped over "
                                 "stdin/stdout (internal: started by the cross-process lock-step)")
    st.add_argument("--build", default=None)
    st.add_argument("--build-doc", default=None)
    st.add_argument("--bus", required=True)
    st.add_argument("--zenoh-port", type=int, required=True)
    st.add_argument("--controller", default=None)
    return st


def nodes_arg(q) -> None:
    q.add_argument("--nodes", choices=("thread", "process"), default="thread",
                   help="real time: the virtual nodes and the plant in a thread of this process (thread) or in "
                        "a process of their own, with the mocap in a third (process)")
    q.add_argument("--child-priority", type=int, default=0, metavar="N",
                   help="--nodes process: SCHED_FIFO priority 1-99 of the nodes' and the mocap's processes, as "
                        "firmware on processors of its own (0: default scheduling; reported when not permitted)")
    q.add_argument("--child-cpus", default="", metavar="LIST",
                   help="--nodes process: the CPUs (comma-separated, e.g. 1) the nodes' and the mocap's processes run "
                        "on, away from the core the daemon's loop is pinned to (realtime.cpu_affinity), as the robot's "
                        "nodes run on processors of their own (default: anywhere)")


def _summary_line(m: dict) -> str:
    keys = ("baseline", "controller", "collisions", "clearance_min_m", "avoidance_clearance_min_m", "avoidance_gain_m",
            "d_min_m", "head_error_rms_m", "head_error_max_m", "stability_violations", "jump_at_switch_phi_dot",
            "jump_at_switch_rho_dot", "max_jump_phi_dot", "mode_switches", "ticks", "overruns")
    parts = []
    for k in keys:
        v = m.get(k)
        if v is None:
            continue
        parts.append(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}")
    lat = m.get("lateness_us", {})
    if m.get("clock") == "lockstep":
        parts.append("lateness_us=n/a (lock-step: the simulator owns time)")
    else:
        parts.append(f"lateness_us p50/p99/max={lat.get('p50', 0):.0f}/{lat.get('p99', 0):.0f}/{lat.get('max', 0):.0f}")
    if "cyclictest_us" in m:
        c = m["cyclictest_us"]
        parts.append(f"cyclictest_us p50/p99/max={c['p50']:.0f}/{c['p99']:.0f}/{c['max']:.0f}")
    parts.append(f"final_state={m.get('final_state')}")
    if "stability_margin_plant_min_m" in m:
        parts.append(f"plant_margin_min={m['stability_margin_plant_min_m']:.4f}m")
    if m.get("tip_events"):
        parts.append("TIPPED t=" + ",".join(f"{e['t']:.2f}" for e in m["tip_events"]))
    if m.get("trips"):
        parts.append("trips=" + ",".join(f"{k}:{v}" for k, v in m["trips_by_cause"].items()))
    return " ".join(parts)


def _expect_failures(sc, m: dict) -> list[str]:
    out = [f"tipped at t={ev['t']:.2f} s on axes {ev['grounded']} (margin {ev['margin_m']:.4f} m)"
           for ev in m.get("tip_events", [])]
    e = sc.expect or {}
    if e.get("collisions") is not None and m.get("collisions", 0) > e["collisions"]:
        out.append(f"collisions {m['collisions']} > {e['collisions']}")
    if e.get("head_error_max_m") is not None and m.get("head_error_max_m", 0.0) > e["head_error_max_m"]:
        out.append(f"head_error_max_m {m['head_error_max_m']:.4f} > {e['head_error_max_m']}")
    if e.get("stability_violations") is not None and m.get("stability_violations", 0) > e["stability_violations"]:
        out.append(f"stability_violations {m['stability_violations']} > {e['stability_violations']}")
    return out


@quiet_pipe
def main(argv=None) -> int:
    from amrd.extras import MissingExtra

    try:
        return _main(argv)
    except MissingExtra as e:
        print(f"amr-hil: {e}", file=sys.stderr)
        return 2


def _main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] == ["stepper"]:
        from hil.procs.stepper import main as stepper_main

        return stepper_main(_stepper_parser().parse_args(argv[1:]))
    args = _parser().parse_args(argv)
    if args.cmd == "commission":
        return _commission(args)
    if args.cmd == "fleet":
        from hil.studies.fleet_cli import run as run_fleet

        return run_fleet(args)
    if args.cmd == "list":
        return _list()
    return _scenario_cmd(args)


def _list() -> int:
    from amrd.build.config import shipped_builds

    from hil.run.scenario import load_scenario, shipped_scenarios

    for name in shipped_scenarios():
        sc = load_scenario(name)
        print(f"scenario {name:<16} build {sc.build.name:<10} {sc.duration_s:g} s  {sc.description}")
    print("builds: " + ", ".join(shipped_builds()))
    return 0


def _flag_problem(args) -> str | None:
    """What is wrong with the run / soak flags that can be told before the scenario loads (None: nothing)."""
    from hil.run.runner import HilError, parse_bus

    if hasattr(args, "bus"):
        try:
            parse_bus(args.bus)
        except HilError as e:
            return str(e)
    if args.cmd == "check":
        return None
    if getattr(args, "commissioned", False) and not args.miswire:
        return "--commissioned commissions a miswired robot: add --miswire SPEC (e.g. swap:2/3,invert:4)"
    if getattr(args, "nodes", "thread") == "process" and args.clock != "realtime" and not getattr(args, "serve", False):
        return "--nodes process runs in real time: add --clock realtime"
    if not 0 <= getattr(args, "child_priority", 0) <= 99:
        return f"--child-priority: got {args.child_priority}, expected 0 (default scheduling) to 99"
    if getattr(args, "child_cpus", ""):
        import os

        try:
            cpus = child_cpus(args)
        except ValueError:
            return f"--child-cpus: got {args.child_cpus!r}, expected CPU numbers separated by commas (e.g. 1)"
        if not cpus <= os.sched_getaffinity(0):
            return f"--child-cpus: got {sorted(cpus)}, expected CPUs of this host ({sorted(os.sched_getaffinity(0))})"
    if args.cmd == "soak":
        for flag, v, lo in (("--minutes", args.minutes, 0.0), ("--warmup", args.warmup, -1.0),
                            ("--rss-every", args.rss_every, 0.0)):
            if not (math.isfinite(v) and v > lo):
                return f"{flag}: got {v:g}, expected a {'non-negative' if lo < 0 else 'positive'} number"
    return None


def child_cpus(args) -> set:
    """--child-cpus as a set of CPU numbers (empty: not given); ValueError for anything else."""
    return {int(x) for x in str(getattr(args, "child_cpus", "") or "").split(",") if x.strip()}


def _run_options(args):
    """The RunOptions of `run` / `soak` (the flags were checked by `_flag_problem`)."""
    from hil.run.runner import RunOptions

    if args.cmd == "run":
        args.clock = args.clock or "lockstep"
        opts = RunOptions(bus=args.bus, clock=args.clock, duration=args.duration, seed=args.seed,
                          controller=args.controller, report_dir=args.report, nodes=args.nodes,
                          child_priority=args.child_priority, can_trace=args.can_trace,
                          child_cpus=tuple(sorted(child_cpus(args))))
    else:
        opts = RunOptions(bus=args.bus, clock=args.clock, duration=args.minutes * 60.0, seed=args.seed,
                          controller=args.controller, soak=True, keep_series=False, nodes=args.nodes,
                          child_priority=args.child_priority, warmup_s=args.warmup, rss_every_s=args.rss_every,
                          trace_memory=args.trace_memory, child_cpus=tuple(sorted(child_cpus(args))))
    if args.can_fd:
        opts.build_changes = {"can": {"fd": True}}
    return opts


def _miswired(sc, args, opts) -> None:
    """--miswire / --commissioned into the run's options: the wiring of the simulated robot and, commissioned,
    the calibration commissioning measures for it. Raises MiswireError (one line) on a bad SPEC, HilError when
    commissioning cannot establish a verified calibration."""
    from hil.studies.commission import commission
    from hil.world.miswire import parse
    from hil.run.runner import HilError

    mis = parse(args.miswire, sc.build.n)
    if mis.empty:
        return
    opts.miswire = mis
    if not args.commissioned:
        return
    # the wiring is the robot's, whatever its protocol: commissioning's master speaks classic CAN on one bus
    b = sc.build.with_changes(can={"fd": False, "buses": None})
    cal = commission(b, mis)["calibration"]
    if not cal["verified"]:
        raise HilError(f"commissioning the robot wired {mis.spec!r} left its calibration unverified: "
                       f"{'; '.join(cal['unverified'])}")
    opts.build_changes = {**opts.build_changes, "calibration": cal}


def _scenario_cmd(args) -> int:
    """check / run / soak of a scenario."""
    from amrd.build.schema import ConfigError

    from hil.world.miswire import MiswireError
    from hil.run.runner import HilError, HilRun
    from hil.run.scenario import load_scenario

    problem = _flag_problem(args)
    if problem:
        print(f"amr-hil: {problem}", file=sys.stderr)
        return 2
    try:
        sc = load_scenario(args.scenario, build=getattr(args, "build", None))
    except ConfigError as e:
        print(f"amr-hil: {e}", file=sys.stderr)
        return 2
    if args.cmd == "check":
        print(f"{sc.source}: ok ({sc.name}, build {sc.build.name}, {len(sc.obstacles)} obstacle(s), {len(sc.faults)} fault(s))")
        return 0
    if args.cmd == "run":
        problem = _serve_problem(args)
        if problem:
            print(f"amr-hil: {problem}", file=sys.stderr)
            return 2
        if args.serve:
            return _serve(sc, args)
    opts = _run_options(args)
    try:
        if args.cmd == "run":
            _miswired(sc, args, opts)
        run = HilRun(sc, opts)
        m = run.run()
    except (HilError, ConfigError, MiswireError) as e:
        print(f"amr-hil: {e}", file=sys.stderr)
        return 3 if isinstance(e, HilError) else 2
    except KeyboardInterrupt:
        print("amr-hil: interrupted", file=sys.stderr)
        return 130
    if args.cmd == "soak":
        m = _soak_summary(m)
    if args.cmd == "run" and args.compare:
        try:
            m = _compare(sc, args, run, m)
        except (HilError, ConfigError) as e:
            print(f"amr-hil: {e}", file=sys.stderr)
            return 3
    _print_result(args, m)
    return _judge(args, sc, m)


def report_line(r: dict) -> str:
    """What one run wrote into --report: `--compare` runs write into the same folder, so the line says whose
    files they are (it said "(8 files)" then "(9 files)" of one folder that holds 17)."""
    rep = r["report"]
    who = f" of the {r['controller']} run" if r.get("controller") else ""
    base = r.get("baseline")
    if base:
        who = f" of the {base} baseline"
    n = len(rep["files"])
    return f"report: {rep['dir']} ({n} file{'' if n == 1 else 's'}{who})"


def _print_result(args, m: dict) -> None:

    if args.json:
        print(json.dumps(json_safe(m)))
        return
    results = [m] if "jump_ratio" not in m else [m["smooth"], m["previous"]]
    for r in results + ([m["grounded"]] if "grounded" in m else []):
        print(_summary_line(r))
        if "report" in r:
            print(report_line(r))
    if "jump_ratio" in m:
        print("previous / smooth joint-rate jump: "
              + ", ".join(f"{k} {v:.1f}x" for k, v in m["jump_ratio"].items() if v is not None))
        print(f"verdict: {'PASS' if m['verdict']['pass'] else 'FAIL'}: {m['verdict']['why']}")
    if args.cmd == "soak":
        from hil.results.soak_verdict import verdict_lines

        brief = {k: m[k] for k in ("overruns", "faults", "lost_frames", "collisions_not_running", "trips_by_cause",
                                   "stall_witnesses") if k in m}
        print(json.dumps(json_safe({**brief, "recoveries": len(m.get("recoveries", []))})))
        print("\n".join(verdict_lines(m["verdict"])))


def _judge(args, sc, m: dict) -> int:
    """Exit 1 when a run misses its scenario's expectations or a soak fails its verdict."""
    results = [m] if "jump_ratio" not in m else [m["smooth"], m["previous"]]
    fails = [f for r in results for f in _expect_failures(sc, r)] if args.cmd == "run" and not sc.faults else []
    if args.cmd == "soak" and not sc.faults and not m["verdict"]["pass"]:
        fails = [m["verdict"]["why"]]
    for f in fails:
        print(f"amr-hil: {'soak failed' if args.cmd == 'soak' else 'expectation failed'}: {f}", file=sys.stderr)
    for r in results:
        if r.get("nodes_behind"):
            print(f"amr-hil: {r['nodes_behind']}", file=sys.stderr)
    return 1 if fails else 0


DEFAULT_LISTEN = "tcp/127.0.0.1:7447"


def _serve_problem(args) -> str | None:
    """What is wrong with the --serve / --listen flags (None: nothing); parsed before anything opens."""
    from hil.run.runner import HilError
    from hil.run.serve import parse_listen

    if not args.serve:
        return "--listen needs --serve (a scripted run listens on a free port)" if args.listen else None
    for flag in ("report", "compare"):
        if getattr(args, flag):
            return f"--{flag} is not available with --serve: drop it (record the session with amrctl record)"
    if args.clock == "lockstep":
        return "--serve runs in real time: drop --clock lockstep"
    if args.nodes == "process" or args.child_priority:
        return ("--nodes process / --child-priority are not available with --serve: the served robot's nodes "
                "run in a thread of this process (drop them)")
    if args.duration is not None and not (args.duration > 0 and math.isfinite(args.duration)):
        return f"--duration: got {args.duration:g}, expected a positive number of seconds"
    try:
        parse_listen(args.listen or DEFAULT_LISTEN)
    except HilError as e:
        return str(e)
    return None


def serve_options(args):
    """The RunOptions of `run --serve` (the flags were checked by `_serve_problem`): --can-trace too, so the
    served session's frames can be decoded afterwards (docs/hil.md)."""
    from hil.run.runner import RunOptions

    opts = RunOptions(bus=args.bus, clock="realtime", duration=args.duration, seed=args.seed,
                      controller=args.controller, serve=True, listen=args.listen or DEFAULT_LISTEN,
                      keep_series=False, cyclictest=False, can_trace=args.can_trace)
    if args.can_fd:
        opts.build_changes = {"can": {"fd": True}}
    return opts


def _serve(sc, args) -> int:
    """`amr-hil run --serve`: announce the endpoint, serve until --duration, Ctrl-C or SIGTERM, then print
    the session's summary line (or --json)."""
    import signal

    from amrd.build.schema import ConfigError

    from hil.world.miswire import MiswireError
    from hil.run.runner import HilError, HilRun

    opts = serve_options(args)

    def on_term(signum, frame):
        raise KeyboardInterrupt

    from amrd.runtime import journal

    journal.configure("notice", threaded=True)  # the daemon's state changes, warnings and errors on stderr, with
    # time and level, written off the control thread as amrd run writes them
    old = signal.signal(signal.SIGTERM, on_term)
    try:
        _miswired(sc, args, opts)
        run = HilRun(sc, opts)
        run.announce = lambda lines: print("\n".join(lines), flush=True)
        m = run.run()
    except (HilError, ConfigError, MiswireError) as e:
        print(f"amr-hil: {e}", file=sys.stderr)
        return 3 if isinstance(e, HilError) else 2
    except KeyboardInterrupt:  # before the robot was up
        print("amr-hil: interrupted", file=sys.stderr)
        return 130
    finally:
        signal.signal(signal.SIGTERM, old)
    if args.json:
        print(json.dumps(json_safe(m)), flush=True)
    else:
        print(f"amr-hil: session ended after {m['duration_s']:.1f} s", flush=True)
        print(_summary_line(m), flush=True)
    return 0


def _compare(sc, args, run, m: dict) -> dict:
    """Run the other controller and the grounded baseline with the same scenario, seed and options.

    Returns {"smooth": metrics, "previous": metrics, "grounded": metrics, "jump_ratio": {...}}; with
    --report, both controllers' reports and an overlay of their joint rates are written. The scenario's
    `expect` criteria apply to the two controllers, not to the baseline (it is expected to collide).
    """
    from amrd.sim.metrics import avoidance_gain, jump_ratio

    from hil.results.metrics import compare_verdict, true_clearance
    from hil.run.runner import GROUNDED_BASELINE, HilRun, RunOptions

    first = run.build.controller
    other = "previous" if first == "smooth" else "smooth"
    fd = {"can": {"fd": True}} if args.can_fd else {}
    opts = RunOptions(bus=args.bus, clock=args.clock, duration=args.duration, seed=args.seed, controller=other,
                      report_dir=args.report, build_changes=dict(fd), nodes=args.nodes,
                      child_priority=args.child_priority)
    run2 = HilRun(sc, opts)
    m2 = run2.run()
    runs = {first: (run, m), other: (run2, m2)}
    sm, pr = runs["smooth"][1], runs["previous"][1]
    ratio = jump_ratio(sm, pr)
    # every axis grounded: A_sigma has all its rows, B_sigma = B is square and invertible, so the null-space
    # term of (17) and (21) vanishes and both controllers give u = B^-1 A v; the first run's controller is used
    gopts = RunOptions(bus=args.bus, clock=args.clock, duration=args.duration, seed=args.seed, controller=first,
                       build_changes={**GROUNDED_BASELINE, **fd}, nodes=args.nodes, child_priority=args.child_priority)
    grun = HilRun(sc, gopts)
    gr = grun.run()
    gr["baseline"] = "grounded"
    tg, cg = true_clearance(grun)
    for r, mm in runs.values():  # the avoidance over the grounded baseline at matched ticks
        tr, cr = true_clearance(r)
        mm["avoidance_gain_m"] = avoidance_gain(tr, cr, tg, cg, mm.get("avoidance_from_s", 2.0 * r.build.dT))
    if args.report:
        from pathlib import Path

        from amrd.sim.plots import overlay_phi_dot

        from hil.results.report import plot_series

        path = overlay_phi_dot({c: plot_series(r) for c, (r, _) in runs.items()}, run.build.n,
                               Path(args.report) / f"{sc.name}_phi_dot_compare.png")
        m2.setdefault("report", {"dir": args.report, "files": []})["files"].append(path.name)
    doc = {"smooth": sm, "previous": pr, "grounded": gr, "jump_ratio": ratio}
    doc["verdict"] = compare_verdict(doc)
    return doc


def _soak_summary(m: dict) -> dict:
    c = m.get("can_counters", {})
    m["faults"] = {"final_state": m.get("final_state"), "daemon_faults": m.get("daemon_faults"),
                   "fault_reason": m.get("fault_reason"), "stop_reason": m.get("stop_reason"),
                   "node_timeouts": m.get("frames", {}).get("node_timeouts", 0)}
    m["lost_frames"] = {"command_gaps": m.get("frames", {}).get("command_gaps", 0),
                        "rx_overflow": c.get("rx_overflow", 0), "tx_errors": c.get("tx_errors", 0),
                        "decode_errors": c.get("decode_errors", 0)}
    m["verdict"] = soak_verdict(m)
    return m


def soak_verdict(m: dict) -> dict:
    """hil.results.soak_verdict.soak_verdict: memory after the warm-up, trips not the host's, telemetry lost."""
    from hil.results.soak_verdict import soak_verdict as verdict

    return verdict(m)




def _commission(args) -> int:
    """Exit 0: clean; 1: findings; 2: a bad --build / --miswire."""
    from amrd.commission import report
    from amrd.build.config import load_build
    from amrd.build.schema import ConfigError

    from hil.studies.commission import commission
    from hil.world.miswire import MiswireError, parse

    try:
        b = load_build(args.build)
        mis = parse(args.miswire, b.n)
    except (ConfigError, MiswireError) as e:
        print(f"amr-hil commission: {e}", file=sys.stderr)
        return 2
    out = commission(b, mis, pose=not args.no_pose, preset=args.plant)
    if args.json:
        print(json.dumps(out, default=float))
    else:
        print(report.text(out))
    return 0 if out["clean"] else 1


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
