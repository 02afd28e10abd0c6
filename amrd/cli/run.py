"""`amrd run`: the daemon as a service.

    amrd run --config FILE|NAME [--can-interface X --can-channel Y] [--zenoh-connect EP ...]
             [--zenoh-listen EP ...] [--zenoh-config FILE] [--max-seconds S] [--can-trace FILE]

There is no short `-c` (in zenoh's tools and amrctl it is the zenoh config file, here --zenoh-config).

SIGTERM / SIGINT -> clean shutdown (stop command to the nodes, telemetry flushed, zenoh closed),
exit 0. A configuration error (including a malformed zenoh endpoint or a missing or invalid zenoh
config file) exits 2 with the key named, and so does another daemon already holding this robot's
name on the zenoh network (amr/R/alive); any other start-up failure (e.g. the listen port in use)
exits 1. Each is one line on stderr.
sd_notify is used when $NOTIFY_SOCKET is set (Type=notify units).
"""
from __future__ import annotations

import argparse
import signal
import sys


class _ShortC(argparse.Action):
    def __call__(self, parser, namespace, values, option_string=None):
        parser.error("-c is not a flag of amrd run: the robot build is --config FILE|NAME, a zenoh config "
                     "file is --zenoh-config FILE")


def add_run_parser(subparsers):
    p = subparsers.add_parser("run", help="run the controller daemon (fixed-rate loop: zenoh in, CAN out)",
                              description=__doc__.split("\n\n")[0])
    p.add_argument("--config", required=True, metavar="FILE|NAME", help="robot build file or shipped build name")
    p.add_argument("--zenoh-config", metavar="FILE", help="zenoh JSON5 config file (overrides zenoh.config_file)")
    # `-c` is the zenoh config in zenoh's tools and amrctl but would be the build here: no short flag, and
    # a line that says which long one is meant
    p.add_argument("-c", nargs="?", action=_ShortC, help=argparse.SUPPRESS)
    p.add_argument("--can-interface", metavar="X", help="python-can interface (overrides can.interface)")
    p.add_argument("--can-channel", metavar="Y", help="python-can channel (overrides can.channel)")
    p.add_argument("--can-trace", metavar="FILE", help="log every CAN frame (.blf/.asc/.log) (overrides can.trace)")
    p.add_argument("--zenoh-connect", "-e", action="append", metavar="EP", help="zenoh endpoint to connect to (repeatable)")
    p.add_argument("--zenoh-listen", "-l", action="append", metavar="EP", help="zenoh endpoint to listen on (repeatable)")
    p.add_argument("--max-seconds", type=float, metavar="S", help="stop after S seconds (tests, benchmarks)")
    p.add_argument("--log-level", choices=("debug", "info", "notice", "warning", "error"), default="info",
                   help="journal/stderr log level (default info; mode switches are debug)")
    p.set_defaults(func=run_command)
    return p


def run_command(args) -> int:
    from amrd.cli.check import check_runnable
    from amrd.build.config import ConfigError, load_build
    from amrd.io.sdnotify import SdNotifier
    from amrd.version import package_version
    from amrd.runtime import interpreter, journal
    from amrd.io.zenoh.config import ZenohConfigError, ZenohOpenError
    from amrd.runtime.daemon import Daemon
    from amrd.io.links import make_daemon
    from amrd.runtime.ports import StartRefused

    log = journal.configure(args.log_level, threaded=True)  # event lines written off the control thread

    try:
        build = load_build(args.config)
        changes = {}
        can_sec = {}
        if args.can_interface:
            can_sec["interface"] = args.can_interface
        if args.can_channel:
            if build.can.buses:
                raise ConfigError([("--can-channel", f"this build has {len(build.can.buses)} CAN buses (can.buses): "
                                                     f"set their channels there")], str(args.config))
            can_sec["channel"] = args.can_channel
        if args.can_trace:
            can_sec["trace"] = args.can_trace
        if can_sec:
            changes["can"] = can_sec
        z = {}
        if args.zenoh_connect:
            z["connect"] = list(args.zenoh_connect)
        if args.zenoh_listen:
            z["listen"] = list(args.zenoh_listen)
        if args.zenoh_config:
            z["config_file"] = args.zenoh_config
        if z:
            changes["zenoh"] = z
        if changes:
            build = build.with_changes(**changes)
        check_runnable(build, str(args.config))
    except ConfigError as e:
        print(f"amrd run: {e}", file=sys.stderr)
        return 2
    notify = SdNotifier.from_env()
    try:
        d = make_daemon(build, notify=notify)
        d.open()
    # the user must change something first: a twin daemon, the zenoh config, a CAN bus or trace that cannot be
    # used (amrd.io.can.link.CanSetupError is a ConfigError)
    except (StartRefused, ZenohConfigError, ConfigError) as e:
        _close_quietly(locals().get("d"))
        print(f"amrd run: {e}", file=sys.stderr)
        return 2
    except ZenohOpenError as e:
        _close_quietly(locals().get("d"))
        print(f"amrd run: cannot start: {e}", file=sys.stderr)
        return 1
    except Exception as e:
        print(f"amrd run: cannot start: {type(e).__name__}: {e}", file=sys.stderr)
        return 1

    def on_signal(signum, frame):
        d.request_shutdown()

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGTERM, signal.SIGINT)}
    try:
        until = d.clock.now() + args.max_seconds if args.max_seconds else None
        log.log(journal.NOTICE, "amrd %s: %s at %g Hz, robot %s, CAN %s:%s, selection %s, %s", package_version(),
                build.name, build.rate_hz, build.section('zenoh')['robot'], build.section('can')['interface'],
                ",".join(b["channel"] for b in build.can.buses) if build.can.buses else build.can.channel,
                d.selector_worker, interpreter.summary())
        d.run(until=until)
    finally:
        d.close()
        for s, h in old.items():
            signal.signal(s, h)
        _log_stopped(log, d)
    return 0


def _log_stopped(log, d) -> None:
    """The run's last line, after the daemon's own event lines (the journal's writer drained first)."""
    from amrd.runtime import journal

    journal.drain()
    st = d.stats
    log.log(journal.NOTICE, "amrd: stopped in %s after %d ticks, %d overruns, lateness p99 %.0f µs",
            d.state, st['ticks'], st['overruns'], st['lateness_us']['p99'])


def _close_quietly(d) -> None:
    if d is not None:
        try:
            d.close()
        except Exception:
            pass


def main(argv=None) -> int:
    """Stand-alone entry (`python -m amrd.cli.run run --config ...`)."""
    ap = argparse.ArgumentParser(prog="amrd")
    sub = ap.add_subparsers(dest="cmd", required=True)
    add_run_parser(sub)
    a = ap.parse_args(argv)
    return a.func(a)


if __name__ == "__main__":
    sys.exit(main())
