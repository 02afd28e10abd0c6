"""`amrd` command line: run (the daemon), sim (the paper's simulation), check-config, bench."""
from __future__ import annotations

import argparse
import json
import sys

from amrd.build.config import ConfigError, load_build, shipped_builds
from amrd.extras import MissingExtra
from amrd.pipes import quiet_pipe


def _progress_printer(label: str):
    if not sys.stderr.isatty():
        return None

    def show(i, total):
        pct = 100.0 * i / total
        end = "\n" if i == total else ""
        sys.stderr.write(f"\r{label}: {i}/{total} steps ({pct:5.1f} %)" + end)
        sys.stderr.flush()

    return show


def cmd_check_config(args) -> int:
    """Each file: one line "ok" on stdout, or its problems on stderr. Exit 0 if all are runnable, 2 if not
    (the exit status of `amrd run` on a config error)."""
    from amrd.cli.check import load_runnable
    from amrd.model.modes import mode_table

    ok = True
    for f in args.files:
        try:
            b = load_runnable(f)
        except ConfigError as e:
            print(str(e), file=sys.stderr)
            ok = False
            continue
        t = mode_table(b)
        print(f"{f}: ok — build {b.name!r}, n={b.n}, n_w={b.n_w}, {len(t)} {t.kind} modes, {b.rate_hz:g} Hz, dT={b.dT:g} s")
    return 0 if ok else 2


def _print_sim(s: dict) -> None:
    print(f"{s['build']}: {s['controller']} controller, {s['n_modes']} {s['modes']} modes, {s['duration_s']:g} s")
    for k in ("head_error_max_m", "head_error_final_m", "clearance_min_m", "collisions", "d_min_m",
              "avoidance_clearance_min_m", "avoidance_gain_m", "jump_at_switch_phi_dot", "jump_at_switch_rho_dot",
              "max_jump_phi_dot", "max_jump_rho_dot", "max_abs_phi_dot", "rate_limited_steps", "min_singularity",
              "selections", "selection_ms_median", "stability_violations", "mode_switches", "stop_reason"):
        if k in s:
            print(f"  {k:26s} {s[k]:.6g}" if isinstance(s[k], float) else f"  {k:26s} {s[k]}")


def cmd_sim(args) -> int:
    from amrd.sim.metrics import avoidance_gain, jump_ratio
    from amrd.sim.simulate import simulate
    from amrd.sim.inputs import sim_inputs

    build, kw = sim_inputs(args, load_build(args.build))
    runs = {}
    controllers = [args.controller]
    if args.compare or (args.plot and args.compare is None):
        controllers = ["smooth", "previous"]
    for c in controllers:
        runs[c] = simulate(build, controller=c, modes=args.modes, duration=args.duration,
                           progress=_progress_printer(f"sim {c}"), **kw)
    main = runs[args.controller]
    if args.compare:  # the grounded baseline: the avoidance gain of each controller at matched times
        g = simulate(build, controller=args.controller, modes="grounded", duration=args.duration,
                     progress=_progress_printer("sim grounded"), **kw)
        for r in runs.values():
            r.summary["avoidance_gain_m"] = avoidance_gain(r.series["t"], r.series["clearance"], g.series["t"],
                                                           g.series["clearance"], r.summary["avoidance_from_s"])
        runs["grounded"] = g
    for r in runs.values():
        if r.summary["stop_reason"]:
            print(f"sim {r.summary['controller']}: the supervisor stopped the robot at t = {r.summary['stopped_at_s']:g} s "
                  f"({r.summary['stop_reason']})", file=sys.stderr)
    if args.plot:
        from amrd.sim import plots

        paths = plots.paper_figures(build, main.series, args.plot, prefix=f"{args.controller}_{main.summary['modes']}",
                                    title=f"{build.name}, {args.controller} controller, {main.summary['modes']} modes")
        pair = {c: r for c, r in runs.items() if c in ("smooth", "previous")}
        if len(pair) > 1:
            for c, r in pair.items():
                if c != args.controller:
                    paths += plots.paper_figures(build, r.series, args.plot, prefix=f"{c}_{r.summary['modes']}",
                                                 title=f"{build.name}, {c} controller, {r.summary['modes']} modes")
            from pathlib import Path

            paths.append(plots.overlay_phi_dot({c: r.series for c, r in pair.items()}, build.n,
                                               Path(args.plot) / "phi_dot_compare.png"))
        for p in paths:
            print(f"wrote {p}", file=sys.stderr)
    doc = main.summary
    if args.compare:
        doc = {"smooth": runs["smooth"].summary, "previous": runs["previous"].summary,
               "grounded": runs["grounded"].summary,
               "jump_ratio": jump_ratio(runs["smooth"].summary, runs["previous"].summary)}
    if args.json:
        print(json.dumps(doc))
        return 0
    for r in runs.values():
        _print_sim(r.summary)
    if args.compare:
        print("previous / smooth: " + ", ".join(f"{k} {v:.1f}x" for k, v in doc["jump_ratio"].items() if v is not None))
    return 0


def cmd_bench(args) -> int:
    try:
        from amrd.bench import main as bench_main
    except ImportError as e:  # pragma: no cover - until the bench lands
        print(f"amrd bench: not available yet ({e})", file=sys.stderr)
        return 2
    return bench_main(args)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="amrd", description="Smooth switching-constraint controller of an articulated mobile robot")
    from amrd.version import VersionAction

    p.add_argument("--version", action=VersionAction, prog="amrd")
    sub = p.add_subparsers(dest="command", required=True)

    c = sub.add_parser("check-config", help="validate robot build files")
    c.add_argument("files", nargs="+", help=f"build files or shipped names ({', '.join(shipped_builds())})")
    c.set_defaults(func=cmd_check_config)

    s = sub.add_parser("sim", help="the paper's section 4 simulation on the kinematic model")
    s.add_argument("--build", default="paper-n8", help="shipped build name or YAML file (default paper-n8)")
    s.add_argument("--controller", choices=("smooth", "previous"), default="smooth")
    s.add_argument("--modes", choices=("reduced", "full", "grounded"), default=None,
                   help="mode table (default: the build's; grounded = one mode, every axis grounded)")
    s.add_argument("--duration", type=float, default=25.0, help="simulated seconds (default 25)")
    s.add_argument("--plot", metavar="DIR", help="write paper-style figures (PNG) into DIR")
    s.add_argument("--compare", dest="compare", action="store_true", default=None,
                   help="also run the other controller and the grounded baseline: JSON {smooth, previous, grounded, "
                        "jump_ratio}, each controller with its avoidance_gain_m (docs/metrics.md)")
    s.add_argument("--no-compare", dest="compare", action="store_false",
                   help="with --plot, do not also run the other controller for the comparison figure")
    s.add_argument("--json", action="store_true", help="print one JSON object of metrics on stdout")
    from amrd.sim.inputs import add_sim_arguments

    add_sim_arguments(s)
    s.set_defaults(func=cmd_sim)

    b = sub.add_parser("bench", help="performance benchmarks (figures and ratios)")
    b.add_argument("--json", action="store_true")
    b.add_argument("--quick", action="store_true", help="fewer repetitions (smoke run)")
    b.add_argument("--skip-loop", action="store_true", help="skip the daemon loop timing part")
    b.add_argument("--only-loop", action="store_true", help="only the daemon loop timing part")
    b.add_argument("--loop-pairs", type=int, default=None, metavar="N",
                   help="most inactive/active run pairs per rate in the loop part: pairs are added until the "
                        "90 %% bootstrap interval of each loop check is on one side of its threshold (from 4 "
                        "pairs on) or N are run, then the check is UNDECIDED (default 16; 2 with --quick)")
    proto = b.add_mutually_exclusive_group()
    proto.add_argument("--can-fd", action="store_true",
                       help="the loop part on CAN FD, protocol 2 (the build's can.fd: true) at every rate: daemon "
                            "and stand-in nodes (default: per rate, the protocol that carries it under 50 %% bus "
                            "load: classic at 100 Hz, FD at 500 Hz)")
    proto.add_argument("--can-classic", action="store_true",
                       help="the loop part on classic CAN, protocol 1, at every rate (500 Hz does not fit a real "
                            "classic bus: 167 %% load)")
    b.add_argument("--skip-robot", action="store_true",
                   help="skip the robot-tick part (the whole tick in real time vs the HIL's nodes in their own "
                        "process at 100 Hz classic, 500 Hz FD, 1 kHz FD on two buses, n = 16 at 500 Hz FD on two)")
    b.add_argument("--robot-seconds", type=float, default=None, metavar="S",
                   help="seconds of motion per robot-tick row (default 10; 3 with --quick; 60 for the long rows)")
    b.add_argument("--robot-nodes-anywhere", action="store_true",
                   help="the robot-tick rows with the HIL's node and mocap processes wherever the scheduler puts "
                        "them (default: on the last CPU, away from the loop's, as the robot's nodes are processors of "
                        "their own)")
    b.set_defaults(func=cmd_bench)

    from amrd.cli.install import add_install_parser

    add_install_parser(sub)

    try:
        from amrd.cli.run import add_run_parser
    except ImportError:
        r = sub.add_parser("run", help="the fixed-rate daemon (not available in this build)")
        r.set_defaults(func=lambda a: (print("amrd run: not available yet", file=sys.stderr), 2)[1])
    else:
        add_run_parser(sub)
    return p


@quiet_pipe
def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except ConfigError as e:
        print(str(e), file=sys.stderr)
        return 2
    except MissingExtra as e:
        print(f"amrd {args.command}: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
