"""`amrctl`: command-line client of amrd over zenoh (status, monitor, commands, record, plot, foxglove; list and
monitor --all over every robot behind a router; commission, on the CAN bus with the daemon stopped).

Connection flags follow zenoh's own tools (z_get, z_sub). Exit codes: 0 ok, 1 the daemon replied
err (or a local failure), 2 usage error, 3 daemon not reachable; `status` 4 in FAULT, 5 in ESTOP;
141 stdout closed by its reader. See docs/amrctl.md.
"""
from __future__ import annotations

import argparse
import json
import contextlib
import math
import os
import signal
import sys
import threading

from amrd.build.endpoints import endpoint_problem
from amrd.pipes import quiet_pipe

from amrd.ctl.completion import add_parser as add_completion, completion_script
from amrd.ctl.examples import add_examples
from amrd.ctl.faults import group_faults
from amrd.ctl.manual import MANUAL_VERBS, add_parsers as add_manual, request as manual_request
from amrd.ctl.nodes import add_parser as add_nodes, healthy as node_healthy, run_nodes
from amrd.ctl.link import DEFAULT_ENDPOINT, EXIT_ERR, EXIT_OK, EXIT_USAGE, CtlError, Link, Target, status_exit
from amrd.ctl.stream import add_parsers as add_stream, run_stream_verb

__all__ = ["main", "build_parser"]

SIMPLE_VERBS = {
    "start": "enable the servos and follow the current trajectory",
    "stop": "controlled stop: rates to zero, all wheels grounded",
    "estop": "emergency stop (latched until reset)",
    "reset": "clear latched faults and return to IDLE",
}


def _finite(s: str) -> float:
    try:
        x = float(s)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {s!r}") from None
    if not math.isfinite(x):
        raise argparse.ArgumentTypeError(f"expected a finite number, got {s!r}")
    return x


def _positive(s: str) -> float:
    x = _finite(s)
    if x <= 0:
        raise argparse.ArgumentTypeError(f"expected a positive number, got {s!r}")
    return x


def _nonnegative(s: str) -> float:
    x = _finite(s)
    if x < 0:
        raise argparse.ArgumentTypeError(f"expected a number >= 0, got {s!r}")
    return x


def _port(s: str) -> int:
    try:
        x = int(s)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a port number, got {s!r}") from None
    if not 0 <= x <= 65535:
        raise argparse.ArgumentTypeError(f"port {x} is not in 0..65535")
    return x


def _robot(s: str) -> str:
    if not s or any(c in s for c in "/*$#?") or s.strip() != s:
        raise argparse.ArgumentTypeError(f"robot name {s!r} must be one key chunk (no '/', '*', '$', '#', '?')")
    return s


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="amrctl", description="Command-line client of the amrd controller daemon (zenoh)")
    from amrd.version import VersionAction

    p.add_argument("--version", action=VersionAction, prog="amrctl")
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
    p.add_argument("-r", "--robot", type=_robot, default="amr1", help="robot name R in amr/R/... (default amr1)")
    p.add_argument("--timeout", type=_positive, default=2.0, metavar="S", help="reply timeout in seconds (default 2)")
    sub = p.add_subparsers(dest="verb", required=True, metavar="VERB")

    s = sub.add_parser("status", help="query the daemon's status")
    s.add_argument("--json", action="store_true", help="print the raw result as JSON")
    for verb, h in SIMPLE_VERBS.items():
        v = sub.add_parser(verb, help=h)
        if verb == "start":
            v.add_argument("--force", action="store_true",
                           help='start {"force": true}: also on a build whose calibration is marked unverified '
                                "(never without a pose, feedback, or with a fault)")
    t = sub.add_parser("trajectory", help="set the head's desired trajectory, from the current pose (a KIND) or "
                                          "from a CSV file (--file)")
    t.add_argument("--file", metavar="PATH",
                   help="a desired head path from a CSV file: 't,x,y,theta' samples or 'x,y' waypoints "
                        "(amrd/trajectory_file.py), validated here before it is sent")
    t.add_argument("--path-speed", type=_positive, default=None, metavar="V", help="--file waypoints: speed [m/s]")
    t.add_argument("--path-frame", choices=("world", "start"), default="world",
                   help="--file: the points in the world frame (default) or relative to the head's pose at the "
                        "start")
    t.add_argument("--build", metavar="NAME|FILE",
                   help="--file: check the speed limit (limits.wheel_rate * r_w) of this build (default: the "
                        "daemon's, from its config)")
    tk = t.add_subparsers(dest="kind", required=False, metavar="KIND")
    tl = tk.add_parser("line", help="straight line ahead of the head")
    tl.add_argument("--speed", type=_finite, required=True, metavar="V", help="speed [m/s]")
    ta = tk.add_parser("arc", help="circular arc (radius > 0 turns left, < 0 right)")
    ta.add_argument("--speed", type=_finite, required=True, metavar="V", help="speed [m/s]")
    ta.add_argument("--radius", type=_finite, required=True, metavar="R", help="signed radius [m]")
    tk.add_parser("hold", help="hold the current pose")
    tk.add_parser("paper", help="the paper's section 4 trajectory")
    c = sub.add_parser("config", help="print the daemon's build document (YAML)")
    c.add_argument("--json", action="store_true", help="print JSON instead of YAML")
    ls = sub.add_parser("list", help="every robot alive on the zenoh network (behind a router) and its state")
    ls.add_argument("--json", action="store_true", help="print {robot: {alive, status}} as JSON")
    m = sub.add_parser("monitor", help="live view of telemetry and events")
    m.add_argument("--duration", type=_positive, metavar="S", help="stop after S seconds (default: until Ctrl-C)")
    m.add_argument("--all", action="store_true", help="every robot (amr/*), one line each, instead of --robot's")
    m.add_argument("--json", action="store_true", help="every sample as a JSON line {key, rx, payload} (as record)")
    add_stream(sub)
    r = sub.add_parser("record", help="record telemetry and events to JSON lines (or MCAP)")
    r.add_argument("file", metavar="FILE")
    r.add_argument("--duration", type=_positive, metavar="S", help="stop after S seconds (default: until Ctrl-C)")
    r.add_argument("--format", choices=("jsonl", "mcap"), default="jsonl",
                   help="jsonl (default): the documents as received; mcap: the Foxglove channels of `foxglove`")
    r.add_argument("--build", metavar="NAME|FILE", help="mcap: build geometry (default: the daemon's config)")
    fx = sub.add_parser("foxglove", help="serve telemetry and events live on a Foxglove WebSocket")
    fx.add_argument("--port", type=_port, default=8765, metavar="P", help="WebSocket port (default 8765; 0: any free)")
    fx.add_argument("--host", default="127.0.0.1", metavar="ADDR", help="address to listen on (default 127.0.0.1)")
    fx.add_argument("--duration", type=_positive, metavar="S", help="stop after S seconds (default: until Ctrl-C)")
    fx.add_argument("--build", metavar="NAME|FILE", help="build geometry (default: the daemon's config)")
    fx.add_argument("--scene-hz", type=_nonnegative, default=10.0, metavar="HZ",
                    help="SceneUpdates per second at most (default 10; 0: one per telemetry document)")
    pl = sub.add_parser("plot", help="paper-style figures (PNG) from a recording")
    pl.add_argument("file", metavar="FILE")
    pl.add_argument("--out", required=True, metavar="DIR", help="output folder")
    pl.add_argument("--build", metavar="NAME|FILE", help="build geometry (default: the recording's config record)")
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


PASSWORD_ENV = "AMRCTL_PASSWORD"


def _password(a) -> str | None:
    """The usrpwd password: --password-file, then --password, then $AMRCTL_PASSWORD; required with --user."""
    sources = [x for x in ("password_file", "password") if getattr(a, x)]
    if len(sources) > 1:
        raise CtlError("give the password once: --password-file or --password", EXIT_USAGE)
    pw = None
    if a.password_file:
        try:
            with open(a.password_file, encoding="utf-8") as f:
                pw = f.readline().rstrip("\r\n")
        except (OSError, UnicodeDecodeError) as e:
            why = e.strerror if isinstance(e, OSError) else "not UTF-8 text"
            raise CtlError(f"--password-file {a.password_file}: cannot read it ({why})", EXIT_USAGE) from None
        if not pw:
            raise CtlError(f"--password-file {a.password_file}: the first line is empty", EXIT_USAGE)
    elif a.password is not None:
        pw = a.password
    elif a.user is not None:
        pw = os.environ.get(PASSWORD_ENV) or None
    if a.user is None and pw is not None:
        raise CtlError("a password without --user: give --user NAME too", EXIT_USAGE)
    if a.user is not None and not pw:
        raise CtlError(f"--user {a.user} needs a password: --password-file FILE, ${PASSWORD_ENV} or --password",
                       EXIT_USAGE)
    return pw


def _target(a) -> Target:
    for flag, eps in (("-e/--connect", a.connect), ("-l/--listen", a.listen)):
        for ep in eps:
            p = endpoint_problem(ep)
            if p:
                raise CtlError(f"{flag}: {p}", EXIT_USAGE)
    return Target(robot=a.robot, connect=tuple(a.connect), listen=tuple(a.listen), mode=a.mode, config_file=a.config,
                  multicast_scouting=not a.no_multicast_scouting, timeout=a.timeout, user=a.user,
                  password=_password(a))


def _yaml(doc) -> str:
    import yaml

    return yaml.safe_dump(doc, sort_keys=False, allow_unicode=True, default_flow_style=None, width=100).rstrip()


def _print_result(result, out) -> None:
    if result in (None, {}, []):
        print("ok", file=out)
    elif isinstance(result, (dict, list)):
        print(_yaml(result), file=out)
    else:
        print(result, file=out)


def _status_summary(r: dict) -> list[str]:
    """A readable summary of the daemon's status reply (everything is in `status --json`)."""
    if not isinstance(r, dict):
        return [str(r)]
    from amrd.ctl.monitor import timing_line

    r = dict(r)
    head = str(r.pop("state", "?"))
    build, rate = r.pop("build", None), r.pop("rate_hz", None)
    if build is not None:
        head += f"   (build {build}" + (f", {rate:g} Hz" if isinstance(rate, (int, float)) else "") + ")"
    rows = [("state", head)]
    faults = r.pop("faults", [])
    rows.append(("faults", "; ".join(group_faults(faults)) if faults else "none"))
    nodes = r.pop("nodes", None)
    if isinstance(nodes, list) and nodes:
        ok = sum(1 for x in nodes if isinstance(x, dict) and node_healthy(x))
        rows.append(("nodes", f"{ok} of {len(nodes)} answering (amrctl nodes)"))
    for k in ("stop_reason", "fault_reason"):
        if r.get(k):
            rows.append((k.replace("_", " "), str(r[k])))
        r.pop(k, None)
    if "mode" in r:
        mode, label, lifted = r.pop("mode"), r.pop("mode_label", None), r.pop("lifted", None)
        axes = [str(i + 1) for i, x in enumerate(lifted or []) if x]
        rows.append(("mode", f"{mode}" + (f" ({label})" if label else "") + f", lifted axes: {', '.join(axes) or 'none'}"))
    if "pose_seq" in r or "pose_age_s" in r:
        seq, age = r.pop("pose_seq", None), r.pop("pose_age_s", None)
        rows.append(("pose", "none received" if seq is None else
                     f"seq {seq}, age {age:.3f} s" if isinstance(age, (int, float)) else f"seq {seq}"))
    pc = r.pop("pose_clock", None)
    if isinstance(pc, dict) and isinstance(pc.get("offset_s"), (int, float)):
        rows.append(("pose clock", f"source {'behind' if pc['offset_s'] >= 0 else 'ahead'} by {abs(pc['offset_s']):.3f} s "
                                   f"(spread {_figure(pc.get('spread_s'))} s, corrected {_figure(pc.get('applied_s'))} s, "
                                   f"{pc.get('samples')} samples in {_figure(pc.get('window_s'))} s)"))
    for k in ("trajectory", "selection"):
        if isinstance(r.get(k), dict):
            rows.append((k, ", ".join(f"{kk} {_figure(vv)}" for kk, vv in r.pop(k).items())))
    if isinstance(r.get("timing"), dict):
        rows.append(("timing", timing_line(r.pop("timing"))))
    counters = r.pop("counters", None)
    if isinstance(counters, dict):
        nz = [f"{k} {v}" for k, v in counters.items() if v]
        rows.append(("counters", ", ".join(nz) + " (others 0)" if nz else "all 0"))
    rt = r.pop("realtime", None)
    if isinstance(rt, list):
        missed = [f"{x.get('knob')}: {x.get('detail')}" for x in rt
                  if isinstance(x, dict) and x.get("requested") and not x.get("applied")]
        rows.append(("realtime", "; ".join(missed) + " (not applied)" if missed else "as requested"))
    rows += [(k, _figure(v)) for k, v in r.items()]
    w = max(len(k) for k, _ in rows)
    return [f"  {k:<{w}}  {v}" for k, v in rows]


def _figure(v) -> str:
    """A value of the status summary: floats to 4 significant digits without exponents from 100 on (as the
    timing row), lists and documents inline."""
    from amrd.ctl.monitor import figure

    if isinstance(v, float):
        return figure(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_figure(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{k}: {_figure(x)}" for k, x in v.items()) + "}"
    return str(v)


def _request(a) -> tuple[str, dict | None]:
    """The command verb and body of a command invocation."""
    if a.verb in MANUAL_VERBS:
        return manual_request(a)
    if a.verb == "trajectory":
        if (a.kind is None) == (a.file is None):
            raise CtlError("trajectory: give a KIND (line, arc, hold, paper) or --file PATH, not both"
                           if a.kind else "trajectory: give a KIND (line, arc, hold, paper) or --file PATH", EXIT_USAGE)
        if a.file is not None:
            return "trajectory", _file_trajectory(a, _build_speed_max(a.build) if a.build else None)
        if a.path_speed is not None or a.build is not None:
            raise CtlError(f"trajectory {a.kind}: --path-speed and --build go with --file", EXIT_USAGE)
        body = {"type": a.kind}
        if a.kind in ("line", "arc"):
            body["speed"] = a.speed
        if a.kind == "arc":
            body["radius"] = a.radius
        return "trajectory", body
    if a.verb == "call":
        if not a.body.strip():
            return a.cmd, None
        try:
            body = json.loads(a.body)
        except json.JSONDecodeError as e:
            raise CtlError(f"call: body is not JSON: {e}", EXIT_USAGE) from None
        if not isinstance(body, dict):
            raise CtlError("call: body must be a JSON object", EXIT_USAGE)
        return a.cmd, body
    if a.verb == "start" and a.force:
        return "start", {"force": True}
    return a.verb, None


def _file_trajectory(a, speed_max: float | None) -> dict:
    """The trajectory document of `--file`, validated as the daemon validates it (speed within speed_max when
    known); a bad file is a usage error, one line naming the file and its line."""
    from amrd.build.schema import ConfigError
    from amrd.trajectory_file import load_trajectory_csv

    try:
        return load_trajectory_csv(a.file, speed=a.path_speed, frame=a.path_frame, speed_max=speed_max)
    except ConfigError as e:
        raise CtlError(str(e).splitlines()[0], EXIT_USAGE) from None


def _build_speed_max(spec) -> float:
    """limits.wheel_rate * r_w of a build: a shipped name or file (str), or the daemon's config document (dict)."""
    from amrd.build.config import load_build, parse_build
    from amrd.build.schema import ConfigError

    try:
        b = parse_build(spec, "the daemon's config") if isinstance(spec, dict) else load_build(spec)
    except ConfigError as e:
        raise CtlError(f"--build: {str(e).splitlines()[0]}", EXIT_USAGE) from None
    return b.wheel_rate_max * b.r_w


def _send_file_trajectory(a, link, body: dict, out) -> int:
    """Check the file's speeds against the daemon's own build (unless --build gave one), then send it."""
    if a.build is None:
        try:
            speed_max = _build_speed_max(link.command("config"))
        except CtlError as e:
            if e.code != EXIT_USAGE:
                raise
            speed_max = None  # a config this amrctl cannot read: the daemon checks the speeds itself
        if speed_max is not None:
            body = _file_trajectory(a, speed_max)
    _print_result(link.command("trajectory", body), out)
    return EXIT_OK


def _tty(f) -> bool:
    try:
        return f.isatty()
    except (AttributeError, ValueError):
        return False


@contextlib.contextmanager
def _sigterm_as_interrupt():
    """SIGTERM ends monitor/record like Ctrl-C (clean close), when we own the main thread."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def on_term(signum, frame):
        raise KeyboardInterrupt

    old = signal.signal(signal.SIGTERM, on_term)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, old)


def _run(a, out, err, console) -> int:
    if a.verb == "completion":
        print(completion_script(build_parser(), a.shell), file=out)
        return EXIT_OK
    if a.verb == "plot":
        from amrd.ctl.recording import run_plot

        return run_plot(a.file, a.out, a.build, out)
    if a.verb == "commission":
        from amrd.ctl.commission import run_commission

        return run_commission(a, lambda: _target(a), out, err)
    if a.verb == "call" and (not a.cmd or any(c in a.cmd for c in "/*$#?")):
        raise CtlError(f"call: {a.cmd!r} is not a single verb", EXIT_USAGE)
    verb, body = _request(a)  # usage errors before any connection
    if a.verb == "foxglove" or (a.verb == "record" and a.format == "mcap"):
        from amrd.ctl.foxglove_io import require_foxglove

        require_foxglove(f"amrctl {a.verb}" + (" --format mcap" if a.verb == "record" else ""))
    target = _target(a)
    with Link(target) as link:
        if a.verb in ("hz", "echo") or (a.verb == "monitor" and (a.json or (console is None and not _tty(out)))):
            with _sigterm_as_interrupt():
                return run_stream_verb(a, link, out, err)
        if a.verb == "list":
            from amrd.ctl.fleet import run_list

            return run_list(link, a.json, out)
        if a.verb == "monitor" and a.all:
            from amrd.extras import require

            require("rich", "tui", "amrctl monitor")
            from rich.console import Console

            from amrd.ctl.fleet import run_monitor_all

            with _sigterm_as_interrupt():
                return run_monitor_all(link, a.duration, console or Console(file=out))
        if a.verb == "monitor":
            from amrd.extras import require

            require("rich", "tui", "amrctl monitor")
            from rich.console import Console

            from amrd.ctl.monitor import run_monitor

            with _sigterm_as_interrupt():
                return run_monitor(link, a.duration, console or Console(file=out))
        if a.verb == "record" and a.format == "mcap":
            from amrd.ctl.foxglove_io import run_record_mcap

            with _sigterm_as_interrupt():
                return run_record_mcap(link, a.file, a.duration, a.build, err)
        if a.verb == "record":
            from amrd.ctl.recording import run_record

            with _sigterm_as_interrupt():
                return run_record(link, a.file, a.duration, err)
        if a.verb == "foxglove":
            from amrd.ctl.foxglove_io import run_foxglove

            with _sigterm_as_interrupt():
                return run_foxglove(link, a.host, a.port, a.duration, a.build, out, err, a.scene_hz or None)
        if a.verb == "nodes":
            return run_nodes(link, a.json, out)
        if a.verb == "status":
            result = link.command("status")
            if a.json:
                print(json.dumps(result, indent=2), file=out)
            else:
                print(f"amr/{a.robot} at {link.target.where()}", file=out)
                print("\n".join(_status_summary(result)), file=out)
            return status_exit(result)
        if a.verb == "config":
            result = link.command("config")
            print(json.dumps(result, indent=2) if a.json else _yaml(result), file=out)
            return EXIT_OK
        if a.verb == "trajectory" and a.file is not None:
            return _send_file_trajectory(a, link, body, out)
        _print_result(link.command(verb, body), out)
        return EXIT_OK


@quiet_pipe
def main(argv=None, out=None, err=None, console=None) -> int:
    """The `amrctl` console script; returns the exit code (out/err/console are for tests)."""
    out, err = out or sys.stdout, err or sys.stderr
    try:
        a = build_parser().parse_args(argv)
    except SystemExit as e:
        return int(e.code or 0)
    try:
        return _run(a, out, err, console)
    except CtlError as e:
        print(f"amrctl: {e}", file=err)
        return e.code
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:  # stdout closed by its reader (`| head`): quiet_pipe ends the process
        raise
    except ImportError as e:  # amrd.extras.MissingExtra: the message names the extra
        print(f"amrctl {a.verb}: {e}", file=err)
        return EXIT_ERR
    except Exception as e:  # zenoh errors surface as ZError: its message without Rust paths, no traceback
        from amrd.io.zenoh.config import zenoh_error_text

        print(f"amrctl {a.verb}: {zenoh_error_text(e)}", file=err)
        return EXIT_ERR


if __name__ == "__main__":
    sys.exit(main())
