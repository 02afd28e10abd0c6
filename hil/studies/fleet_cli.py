"""`amr-hil fleet`: the command line of `hil.studies.fleet` (N robots behind one zenoh router, loopback)."""
from __future__ import annotations

import json
import sys

from amrd.jsonsafe import json_safe


def add_parser(sub) -> None:
    f = sub.add_parser("fleet", help="N simulated robots (amr1..amrN) through one zenoh router on loopback")
    f.add_argument("--robots", type=int, default=3, metavar="N", help="number of robots (default 3)")
    f.add_argument("--scenario", default="paper", help="shipped scenario name or YAML file (default: paper)")
    f.add_argument("--duration", type=float, default=6.0, help="seconds of motion (default 6)")
    f.add_argument("--seed", type=int, default=None, help="seed of robot 1 (robot i: seed + i - 1)")
    f.add_argument("--controller", choices=("smooth", "previous"), default=None)
    f.add_argument("--router", default=None, metavar="ENDPOINT",
                   help="use this router (e.g. a zenohd on tcp/127.0.0.1:7447) instead of starting one")
    f.add_argument("--acl", default=None, metavar="FILE",
                   help="our router's access control: a zenoh JSON5 file with transport/auth/usrpwd and "
                        "access_control (e.g. systemd/zenoh-robot.json5); needs --credentials")
    f.add_argument("--credentials", default=None, metavar="FILE",
                   help="lines 'daemon USER:PASSWORD' and 'room USER:PASSWORD' for a router with access control")
    f.add_argument("--router-outage", default=None, metavar="T:D",
                   help="kill our router T s after every robot runs, start it again D s later")
    f.add_argument("--rate", type=float, default=None, metavar="HZ",
                   help="the daemons' control rate (default: the scenario build's, 100 Hz for paper); e.g. 50 "
                        "to fit 8 robots' HIL on two cores (docs/fleet.md)")
    f.add_argument("--one-process", action="store_true",
                   help="run every robot's HIL in this process (default: each robot in a process of its own, "
                        "as a robot has its own computer)")
    f.add_argument("--json", action="store_true", help="print the figures as one JSON object on stdout")


def _outage(spec: str | None):
    if spec is None:
        return None
    try:
        t, d = (float(x) for x in spec.split(":"))
    except ValueError:
        raise ValueError(f"--router-outage: got {spec!r}, expected T:D in seconds, e.g. 2:1") from None
    return t, d


def _credentials(path: str | None) -> dict:
    if path is None:
        return {}
    out = {}
    try:
        with open(path, encoding="utf-8") as f:
            lines = [x.strip() for x in f if x.strip() and not x.startswith("#")]
    except (OSError, UnicodeDecodeError) as e:
        raise ValueError(f"--credentials {path}: cannot read it ({getattr(e, 'strerror', None) or 'not UTF-8'})") from None
    for ln in lines:
        role, _, up = ln.partition(" ")
        user, sep, pw = up.strip().partition(":")
        if role not in ("daemon", "room") or not sep or not user or not pw:
            raise ValueError(f"--credentials {path}: line {ln.split(':')[0]!r}...: expected 'daemon USER:PASSWORD' "
                             f"or 'room USER:PASSWORD'")
        out[role] = (user, pw)
    return out


def run(args) -> int:
    from hil.studies.fleet import Fleet, FleetOptions
    from hil.run.options import HilError
    from amrd.build.schema import ConfigError

    try:
        outage = _outage(args.router_outage)
        creds = _credentials(args.credentials)
        if args.acl and not creds:
            raise ValueError("--acl: the robots and the room need credentials on that router: give --credentials FILE")
        opts = FleetOptions(robots=args.robots, scenario=args.scenario, duration=args.duration, seed=args.seed,
                            controller=args.controller, router=args.router, acl_file=args.acl,
                            daemon_auth=creds.get("daemon"), room_auth=creds.get("room"), outage=outage,
                            rate_hz=args.rate, robot_process=not args.one_process)
        fleet = Fleet(opts)
        fleet.announce = lambda lines: print("\n".join(lines), file=sys.stderr if args.json else sys.stdout,
                                             flush=True)
        m = fleet.run()
    except (ValueError, ConfigError) as e:
        print(f"amr-hil fleet: {e}", file=sys.stderr)
        return 2
    except HilError as e:
        print(f"amr-hil fleet: {e}", file=sys.stderr)
        return 3
    except KeyboardInterrupt:
        print("amr-hil fleet: interrupted", file=sys.stderr)
        return 130
    if args.json:
        print(json.dumps(json_safe(m)))
    else:
        for line in summary_lines(m):
            print(line)
    return 0 if not m["not_started"] and all(r["error"] is None for r in m["robots"]) else 3


def summary_lines(m: dict) -> list[str]:
    def g(x, f=".3g"):
        return "—" if x is None else format(x, f)

    out = [f"fleet of {m['robots_n']} at {g(m.get('rate_hz'), 'g')} Hz "
           f"({'a process per robot' if m.get('robot_process') else 'one process'}) via {m['router']}: router telemetry {g(m.get('router_telemetry_per_s'), '.0f')}/s, "
           f"router CPU {g(m.get('router_cpu_pct'), '.1f')} %, HIL CPU per robot {g(m['hil_cpu_pct_per_robot'], '.1f')} %"
           + (f"; not RUNNING at the start: {', '.join(m['not_started'])}" if m["not_started"] else "")]
    for r in m["robots"]:
        lat = r.get("lateness_us") or {}
        out.append(f"  {r['robot']}: {r['final_state']} collisions={r['collisions']} "
                   f"head_error_rms={g(r['head_error_rms_m'])} m lateness p99={g(lat.get('p99'), '.0f')} us "
                   f"telemetry_loss={g(r['telemetry_loss'])} rtt status/start p50={g(r['rtt_status_ms']['p50'])}/"
                   f"{g(r['rtt_start_ms']['p50'])} ms loop CPU={g(r['loop_cpu_pct'], '.1f')} % "
                   f"router lost/reconnected={r['router_lost']}/{r['router_reconnects']}"
                   + (f" error: {r['error']}" if r["error"] else ""))
    return out
