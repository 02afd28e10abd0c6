"""What `amrd sim` is asked to simulate beyond the paper's defaults: the control parameters (dT, the
amplitude of kappa, K), the initial head error, a head path from a CSV file (amrd.trajectory_file) and
obstacles from a file (the obstacle documents of amrd.sim.obstacle_paths, as in a HIL scenario), so that each
of the paper's figures is reproduced from the command line: section 4 is the default, section 5's
`--dT 2 --obstacles hil/scenarios/experiment.yaml`."""
from __future__ import annotations

import argparse
import math

import numpy as np

from amrd.build.config import Build
from amrd.build.schema import ConfigError, F, L, M, load_named_document, validate
from amrd.control.trajectory import from_spec, paper_trajectory
from amrd.sim.obstacle_paths import OBSTACLE, make_track, obstacle_problems, sampler
from amrd.sim.preset import PAPER_PRESET


def _floats(n: int, what: str):
    def parse(text: str):
        try:
            v = [float(x) for x in text.split(",")]
        except ValueError:
            raise argparse.ArgumentTypeError(f"{what}: got {text!r}, expected {n} comma-separated numbers") from None
        if len(v) == 1 and n == 3 and what == "K":
            v = v * 3
        if len(v) != n or not all(math.isfinite(x) for x in v):
            raise argparse.ArgumentTypeError(f"{what}: got {text!r}, expected {n} comma-separated finite numbers")
        return v
    return parse


def add_sim_arguments(s: argparse.ArgumentParser) -> None:
    s.add_argument("--dT", type=float, default=None, metavar="S", help="switching period Delta T [s] (build's: 1)")
    s.add_argument("--kappa-c", type=float, default=None, metavar="C",
                   help="amplitude c of kappa: c (cos(2 pi t / dT) - 1) smooth, -c previous (build's: 1)")
    s.add_argument("--K", type=_floats(3, "K"), default=None, metavar="KX,KY,KT",
                   help="main-task gain K = diag(KX, KY, KT), eq (18) (one number: K = that I)")
    s.add_argument("--head-error", type=_floats(3, "head-error"), default=None, metavar="DX,DY,DTHETA",
                   help="initial head pose w(0) = w_d(0) + (DX, DY, DTHETA) [m, m, rad]")
    s.add_argument("--trajectory", default=None, metavar="CSV",
                   help="desired head path: t,x,y,theta samples or x,y waypoints (docs/zenoh-api.md)")
    s.add_argument("--path-speed", type=float, default=None, metavar="V", help="waypoints' speed [m/s]")
    s.add_argument("--path-frame", choices=("world", "start"), default="world",
                   help="world: the file's coordinates; start: moved so its first point is the start pose")
    s.add_argument("--obstacles", default=None, metavar="YAML",
                   help="obstacles [{id, radius, p0+vel | path | operator}]: a list, or a mapping with an "
                        "`obstacles` list (a HIL scenario file works); default the paper's one point obstacle")
    s.add_argument("--seed", type=int, default=0, help="seed of the obstacle operator model (default 0)")
    s.add_argument("--paper", action="store_true",
                   help="the paper's section 4 as written (Figs 7/8): selection at every t_k from the state at t_k "
                        "(t_0 included), the full mode table, no rate limits, a 10 ms prediction step "
                        "(amrd.sim.preset.PAPER_PRESET; docs/metrics.md)")


_OBSTACLES_DOC = M({"obstacles": L(F("any"))})


def load_obstacles(path: str, seed: int, horizon_s: float):
    """(sampler t -> (positions, velocities), radii (k,)) of an obstacles file; ConfigError naming the key."""

    doc, source = load_named_document(path, "amrd", "obstacles", "obstacles", [])
    items = doc.get("obstacles") if isinstance(doc, dict) else doc
    if not isinstance(items, list):
        raise ConfigError([("obstacles", f"got {type(items).__name__}, expected a list of obstacles")], source)
    v, problems = validate(items, L(OBSTACLE))
    if not problems:
        for i, o in enumerate(v):
            problems += obstacle_problems(o, f"[{i}]")
    if problems:
        raise ConfigError([(f"obstacles{p}" if p.startswith("[") else f"obstacles.{p}", m) for p, m in problems], source)
    tracks = [make_track(o, seed, horizon_s) for o in v]
    return sampler(tracks), np.array([t.radius for t in tracks])


def sim_inputs(args, build: Build) -> tuple[Build, dict]:
    """The build with the CLI's control changes and the keyword arguments of `amrd.sim.simulate`."""


    kw: dict = {}
    if getattr(args, "paper", False):
        build = build.with_changes(**PAPER_PRESET)
        kw["select_at"] = "t_k"
    control: dict = {}
    if args.dT is not None:
        control["dT"] = args.dT
    if args.K is not None:
        control["K"] = args.K
    if args.kappa_c is not None:
        control["kappa"] = {"shape": build.kappa_shape, "c": args.kappa_c}
    if control:
        build = build.with_changes(control=control)
    start = paper_trajectory()(0.0)[0]
    if args.trajectory:
        from amrd.trajectory_file import load_trajectory_csv

        doc = load_trajectory_csv(args.trajectory, speed=args.path_speed, frame=args.path_frame,
                                  speed_max=build.wheel_rate_max * build.r_w)
        traj = from_spec(doc, start, 0.0)
        kw["trajectory"] = traj
        start = traj(0.0)[0]
    if args.head_error is not None:
        kw["w0"] = np.asarray(start, dtype=float) + np.asarray(args.head_error, dtype=float)
    if args.obstacles:
        kw["obstacle"], kw["obstacle_radius"] = load_obstacles(args.obstacles, args.seed, args.duration + 60.0)
    return build, kw
