"""amrctl's command line: the verbs, their arguments and the zenoh connection flags (as in zenoh's z_get /
z_sub); amrd.ctl.main runs what it parses."""
from __future__ import annotations

import argparse

from amrd.ctl.argtypes import finite, nonnegative, port, positive, robot
from amrd.ctl.completion import add_parser as add_completion
from amrd.ctl.examples import add_examples
from amrd.ctl.link import DEFAULT_ENDPOINT
from amrd.ctl.manual import add_parsers as add_manual
from amrd.ctl.nodes import add_parser as add_nodes
from amrd.ctl.stream import add_parsers as add_stream

__all__ = ["build_parser", "PASSWORD_ENV", "SIMPLE_VERBS"]

PASSWORD_ENV = "AMRCTL_PASSWORD"

SIMPLE_VERBS = {
    "start": "enable the servos and follow the current trajectory",
    "stop": "controlled stop: rates to zero, all wheels grounded",
    "estop": "emergency stop (latched until reset)",
    "reset": "clear latched faults and return to IDLE",
}



def _add_connection(p) -> None:
    """The zenoh connection options (as in zenoh's z_get / z_sub)."""
    g = p.add_argument_group("zenoh connection (as in zenoh's z_get / z_sub)")
    g.add_argument("-e", "--connect", action="append", default=[], metavar="ENDPOINT",
                   help=f"endpoint to connect to, repeatable (default {DEFAULT_ENDPOINT})")
    g.add_argument("-l", "--listen", action="append", default=[], metavar="ENDPOINT", help="endpoint to listen on, repeatable")
    g.add_argument("-m", "--mode", choices=("client", "peer"), default=None,
                   help="session mode (default client, or the mode of --config)")
    g.add_argument("-c", "--config", metavar="FILE", help="zenoh JSON5 configuration file, applied first")
    g.add_argument("--no-multicast-scouting", action="store_true", help="disable multicast scouting (and gossip)")
    g.add_argument("--user", help="zenoh usrpwd authentication user (needs a password: --password-file, "
                                  f"${PASSWORD_ENV} or --password)")
    g.add_argument("--password-file", metavar="FILE", help="read the usrpwd password from the first line of FILE")
    g.add_argument("--password", help=f"usrpwd password on the command line (visible to other users: prefer "
                                      f"--password-file or ${PASSWORD_ENV})")


def _add_trajectory(sub) -> None:
    """`trajectory`: a KIND from the current pose, or a CSV file."""
    t = sub.add_parser("trajectory", help="set the head's desired trajectory, from the current pose (a KIND) or "
                                          "from a CSV file (--file)")
    t.add_argument("--file", metavar="PATH",
                   help="a desired head path from a CSV file: 't,x,y,theta' samples or 'x,y' waypoints "
                        "(amrd/trajectory_file.py), validated here before it is sent")
    t.add_argument("--path-speed", type=positive, default=None, metavar="V", help="--file waypoints: speed [m/s]")
    t.add_argument("--path-frame", choices=("world", "start"), default="world",
                   help="--file: the points in the world frame (default) or relative to the head's pose at the "
                        "start")
    t.add_argument("--build", metavar="NAME|FILE",
                   help="--file: check the speed limit (limits.wheel_rate * r_w) of this build (default: the "
                        "daemon's, from its config)")
    tk = t.add_subparsers(dest="kind", required=False, metavar="KIND")
    tl = tk.add_parser("line", help="straight line ahead of the head")
    tl.add_argument("--speed", type=finite, required=True, metavar="V", help="speed [m/s]")
    ta = tk.add_parser("arc", help="circular arc (radius > 0 turns left, < 0 right)")
    ta.add_argument("--speed", type=finite, required=True, metavar="V", help="speed [m/s]")
    ta.add_argument("--radius", type=finite, required=True, metavar="R", help="signed radius [m]")
    tk.add_parser("hold", help="hold the current pose")
    tk.add_parser("paper", help="the paper's section 4 trajectory")


def _add_recordings(sub) -> None:
    """`record`, `foxglove` and `plot`: telemetry kept, served live, drawn."""
    r = sub.add_parser("record", help="record telemetry and events to JSON lines (or MCAP)")
    r.add_argument("file", metavar="FILE")
    r.add_argument("--duration", type=positive, metavar="S", help="stop after S seconds (default: until Ctrl-C)")
    r.add_argument("--format", choices=("jsonl", "mcap"), default="jsonl",
                   help="jsonl (default): the documents as received; mcap: the Foxglove channels of `foxglove`")
    r.add_argument("--build", metavar="NAME|FILE", help="mcap: build geometry (default: the daemon's config)")
    fx = sub.add_parser("foxglove", help="serve telemetry and events live on a Foxglove WebSocket")
    fx.add_argument("--port", type=port, default=8765, metavar="P", help="WebSocket port (default 8765; 0: any free)")
    fx.add_argument("--host", default="127.0.0.1", metavar="ADDR", help="address to listen on (default 127.0.0.1)")
    fx.add_argument("--duration", type=positive, metavar="S", help="stop after S seconds (default: until Ctrl-C)")
    fx.add_argument("--build", metavar="NAME|FILE", help="build geometry (default: the daemon's config)")
    fx.add_argument("--scene-hz", type=nonnegative, default=10.0, metavar="HZ",
                    help="SceneUpdates per second at most (default 10; 0: one per telemetry document)")
    pl = sub.add_parser("plot", help="paper-style figures (PNG) from a recording")
    pl.add_argument("file", metavar="FILE")
    pl.add_argument("--out", required=True, metavar="DIR", help="output folder")
    pl.add_argument("--build", metavar="NAME|FILE", help="build geometry (default: the recording's config record)")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="amrctl", description="Command-line client of the amrd controller daemon (zenoh)")
    from amrd.version import VersionAction

    p.add_argument("--version", action=VersionAction, prog="amrctl")
    _add_connection(p)
    p.add_argument("-r", "--robot", type=robot, default="amr1", help="robot name R in amr/R/... (default amr1)")
    p.add_argument("--timeout", type=positive, default=2.0, metavar="S", help="reply timeout in seconds (default 2)")
    sub = p.add_subparsers(dest="verb", required=True, metavar="VERB")

    s = sub.add_parser("status", help="query the daemon's status")
    s.add_argument("--json", action="store_true", help="print the raw result as JSON")
    for verb, h in SIMPLE_VERBS.items():
        v = sub.add_parser(verb, help=h)
        if verb == "start":
            v.add_argument("--force", action="store_true",
                           help='start {"force": true}: also on a build whose calibration is marked unverified '
                                "(never without a pose, feedback, or with a fault)")
    _add_trajectory(sub)
    c = sub.add_parser("config", help="print the daemon's build document (YAML)")
    c.add_argument("--json", action="store_true", help="print JSON instead of YAML")
    ls = sub.add_parser("list", help="every robot alive on the zenoh network (behind a router) and its state")
    ls.add_argument("--json", action="store_true", help="print {robot: {alive, status}} as JSON")
    m = sub.add_parser("monitor", help="live view of telemetry and events")
    m.add_argument("--duration", type=positive, metavar="S", help="stop after S seconds (default: until Ctrl-C)")
    m.add_argument("--all", action="store_true", help="every robot (amr/*), one line each, instead of --robot's")
    m.add_argument("--json", action="store_true", help="every sample as a JSON line {key, rx, payload} (as record)")
    add_stream(sub)
    _add_recordings(sub)
    from amrd.ctl.commission import add_parser as add_commission

    add_commission(sub)
    add_manual(sub)  # home, jog
    add_nodes(sub)
    cl = sub.add_parser("call", help="send any command verb with a raw JSON body (for debugging)")
    cl.add_argument("cmd", metavar="CMD", help="verb under amr/R/cmd/")
    cl.add_argument("body", nargs="?", default="", metavar="JSON", help="request body (default empty)")
    add_completion(sub)
    add_examples(sub)
    return p
