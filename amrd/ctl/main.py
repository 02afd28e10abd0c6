"""`amrctl`: command-line client of amrd over zenoh (status, monitor, commands, record, plot, foxglove; list and
monitor --all over every robot behind a router; commission, on the CAN bus with the daemon stopped).

Connection flags follow zenoh's own tools (z_get, z_sub). Exit codes: 0 ok, 1 the daemon replied
err (or a local failure), 2 usage error, 3 daemon not reachable; `status` 4 in FAULT, 5 in ESTOP;
141 stdout closed by its reader. See docs/amrctl.md. The arguments: amrd.ctl.parser.
"""
from __future__ import annotations

import contextlib
import json
import signal
import sys
import threading

from amrd.pipes import quiet_pipe

from amrd.ctl.completion import completion_script
from amrd.ctl.link import EXIT_ERR, EXIT_OK, EXIT_USAGE, CtlError, Link, status_exit
from amrd.ctl.nodes import run_nodes
from amrd.ctl.parser import build_parser
from amrd.ctl.request import command_request, send_file_trajectory, target
from amrd.ctl.status import print_result, status_summary, yaml_text
from amrd.ctl.stream import run_stream_verb

__all__ = ["main", "build_parser"]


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

        return run_commission(a, lambda: target(a), out, err)
    if a.verb == "call" and (not a.cmd or any(c in a.cmd for c in "/*$#?")):
        raise CtlError(f"call: {a.cmd!r} is not a single verb", EXIT_USAGE)
    verb, body = command_request(a)  # usage errors before any connection
    if a.verb == "foxglove" or (a.verb == "record" and a.format == "mcap"):
        from amrd.ctl.foxglove_io import require_foxglove

        require_foxglove(f"amrctl {a.verb}" + (" --format mcap" if a.verb == "record" else ""))
    with Link(target(a)) as link:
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
                print("\n".join(status_summary(result)), file=out)
            return status_exit(result)
        if a.verb == "config":
            result = link.command("config")
            print(json.dumps(result, indent=2) if a.json else yaml_text(result), file=out)
            return EXIT_OK
        if a.verb == "trajectory" and a.file is not None:
            return send_file_trajectory(a, link, body, out)
        print_result(link.command(verb, body), out)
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
