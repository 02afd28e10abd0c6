"""The zenoh side of amrctl: one client session, command queries with a timeout, subscriptions.

Exit codes shared by every verb: 0 ok, 1 the daemon replied err (or a local error such as an
unreadable file), 2 usage error, 3 daemon not reachable; `status` also 4 FAULT, 5 ESTOP.
"""
from __future__ import annotations

import json
import time
from dataclasses import dataclass

from amrd import payloads
from amrd.io.zenoh.config import ZenohConfigError, make_config, zenoh_error_text
from amrd.io.zenoh.config import describe_open_error
from amrd.io.zenoh.config import load_config_file

EXIT_OK, EXIT_ERR, EXIT_USAGE, EXIT_UNREACHABLE = 0, 1, 2, 3
EXIT_FAULT, EXIT_ESTOP = 4, 5
STATE_EXIT = {"IDLE": EXIT_OK, "RUNNING": EXIT_OK, "STOPPED": EXIT_OK, "MANUAL": EXIT_OK, "FAULT": EXIT_FAULT, "ESTOP": EXIT_ESTOP}


def status_exit(result) -> int:
    """`amrctl status`'s exit code from the daemon's state: 0 IDLE/RUNNING/STOPPED/MANUAL, 4 FAULT, 5 ESTOP, 1 a state
    this amrctl does not know (or no state in the reply)."""
    state = result.get("state") if isinstance(result, dict) else None
    return STATE_EXIT.get(state, EXIT_ERR)


DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"


class CtlError(Exception):
    """A failure with an exit code and a one-line message for stderr."""

    def __init__(self, msg: str, code: int = EXIT_ERR):
        super().__init__(msg)
        self.code = code


@dataclass
class Target:
    """Where the daemon is and how to reach it (from the global flags)."""

    robot: str = "amr1"
    connect: tuple[str, ...] = ()
    listen: tuple[str, ...] = ()
    mode: str | None = None
    config_file: str | None = None
    multicast_scouting: bool = True
    timeout: float = 2.0
    user: str | None = None
    password: str | None = None

    @property
    def endpoints(self) -> tuple[str, ...]:
        """The connect endpoints in effect (the default one unless -e or -c gives some)."""
        if self.connect:
            return self.connect
        if self.config_file:
            return tuple(_file_value(self.config_file, "connect/endpoints") or ())
        return (DEFAULT_ENDPOINT,)

    def where(self) -> str:
        eps = self.endpoints
        return ", ".join(eps) if eps else "(no connect endpoint: scouting only)"

    def zenoh_config(self):
        mode = self.mode
        if mode is None:
            mode = (_file_value(self.config_file, "mode") if self.config_file else None) or "client"
        connect = self.connect or (() if self.config_file else (DEFAULT_ENDPOINT,))
        # make_config listens only where told (-l, or a list in --config), never on zenoh's tcp/[::]:0 default
        try:
            return make_config(mode=mode, connect=connect, listen=self.listen,
                               multicast_scouting=self.multicast_scouting, config_file=self.config_file,
                               user=self.user, password=self.password)
        except ZenohConfigError as e:
            raise CtlError(str(e), EXIT_USAGE) from None


def _no_reply_when(elapsed: float, timeout: float) -> str:
    """How the query ended without a reply: at the timeout, or earlier when zenoh knew at once that nothing
    serves the key (e.g. a peer session that reached no daemon) — then the wait was not the timeout."""
    if elapsed >= 0.9 * timeout:
        return f"within {timeout:g} s"
    return f"(the query ended after {elapsed:.2f} s, before the {timeout:g} s timeout, with no answer)"


def _file_value(path: str, key: str):

    try:
        conf = load_config_file(path)
    except ZenohConfigError as e:
        raise CtlError(str(e), EXIT_USAGE) from None
    try:
        return json.loads(conf.get_json(key))
    except Exception as e:
        raise CtlError(f"zenoh config file {path}: {key}: {zenoh_error_text(e)}", EXIT_USAGE) from None


class Link:
    """A zenoh session to the robot's key space; use as a context manager."""

    def __init__(self, target: Target):
        self.target = target
        self.keys = payloads.keys(target.robot)
        self.session = None
        self._subs = []

    def __enter__(self) -> "Link":
        import zenoh


        conf = self.target.zenoh_config()
        try:
            self.session = zenoh.open(conf)
        except Exception as e:
            why = describe_open_error(e, self.target.endpoints, self.target.listen)
            if why.startswith("cannot listen"):  # our own -l endpoint: a usage problem, not the daemon's
                raise CtlError(why, EXIT_USAGE) from None
            raise CtlError(f"cannot reach amrd at {self.target.where()}: {why}: is amrd running and reachable "
                           f"there?", EXIT_UNREACHABLE) from None
        return self

    def __exit__(self, *exc) -> None:
        for s in self._subs:
            try:
                s.undeclare()
            except Exception:
                pass
        self._subs.clear()
        if self.session is not None:
            self.session.close()
            self.session = None

    def command(self, verb: str, body: dict | None = None) -> dict:
        """Query amr/R/cmd/<verb>; -> the reply's result, or CtlError (1 on err, 3 on no reply)."""
        key = f"{self.keys['cmd']}/{verb}"
        data = payloads.dumps(body) if body else None
        t = self.target
        t0 = time.monotonic()
        for reply in self.session.get(key, payload=data, timeout=t.timeout):
            if reply.ok is None:
                err = reply.err.payload.to_bytes().decode("utf-8", "replace")
                raise CtlError(f"{verb}: error: {err or 'zenoh error reply'}", EXIT_ERR)
            try:
                doc = payloads.loads(reply.ok.payload.to_bytes(), f"reply from {key}")
            except payloads.PayloadError as e:
                raise CtlError(f"{verb}: unreadable reply: {e}", EXIT_ERR) from None
            if doc.get("ok") is True:
                return doc.get("result", {})
            raise CtlError(f"{verb}: error: {doc.get('error', 'no reason given')}", EXIT_ERR)
        raise CtlError(f"no reply from {key} {_no_reply_when(time.monotonic() - t0, t.timeout)}: is amrd "
                       f"running and reachable at {t.where()}?", EXIT_UNREACHABLE)

    def subscribe(self, name: str, callback) -> None:
        """callback(key: str, raw: bytes) for every sample on the robot's key `name` (state, event, ...)."""
        self.subscribe_key(self.keys[name], callback)

    def subscribe_key(self, expr: str, callback) -> None:
        """callback(key: str, raw: bytes) for every sample on the key expression `expr` (e.g. amr/*/state)."""

        def on_sample(sample):
            callback(str(sample.key_expr), sample.payload.to_bytes())

        self._subs.append(self.session.declare_subscriber(expr, on_sample))


