"""The Foxglove side of amrctl: `amrctl foxglove` (a live WebSocket server) and `amrctl record --format mcap`,
and the MCAP writer the HIL report uses. The messages come from `foxglove_scene` (pure); here they are only
logged on the channels of one `foxglove.Context`, whose sink is the WebSocket server or the MCAP file.

The Foxglove SDK is the optional extra `amrd[foxglove]`: it is imported when one of these runs, never by
the daemon.
"""
from __future__ import annotations

import json
import threading
import time

from amrd import payloads

from .link import EXIT_ERR, EXIT_USAGE, CtlError, Link

EXTRA_HINT = "pip install 'amrd[foxglove]'"


def require_foxglove(what: str):
    """The foxglove module, or CtlError naming the extra to install."""
    try:
        import foxglove  # noqa: F401
        from . import foxglove_scene  # noqa: F401  (imports foxglove.messages)
    except ImportError as e:
        raise CtlError(f"{what} needs the Foxglove SDK (foxglove-sdk, not installed: {e.name}): {EXTRA_HINT}",
                       EXIT_ERR) from None
    return foxglove


class FoxgloveSink:
    """The channels of `foxglove_scene.TOPICS` on one Context; telemetry and event documents in, thread-safe."""

    def __init__(self, context, build=None, robot: str = "amr1", anchor: float | None = None,
                 scene_hz: float | None = None):
        import foxglove
        from foxglove.channels import FrameTransformsChannel, LogChannel, SceneUpdateChannel

        from . import foxglove_scene as fs

        self._fs = fs
        meta = {"robot": robot, "source": "amrd"}
        self.channels = {
            fs.TOPIC_SCENE: SceneUpdateChannel(fs.TOPIC_SCENE, context=context, metadata=meta),
            fs.TOPIC_TF: FrameTransformsChannel(fs.TOPIC_TF, context=context, metadata=meta),
            fs.TOPIC_SIGNALS: foxglove.Channel(fs.TOPIC_SIGNALS, schema=fs.SIGNALS_SCHEMA, context=context,
                                               metadata=meta),
            fs.TOPIC_TELEMETRY: foxglove.Channel(fs.TOPIC_TELEMETRY, schema=fs.TELEMETRY_SCHEMA, context=context,
                                                 metadata=meta),
            fs.TOPIC_LOG: LogChannel(fs.TOPIC_LOG, context=context, metadata=meta),
        }
        self.build = build
        self.scene_hz = scene_hz  # SceneUpdates per second at most (None: one per telemetry document)
        self.view = fs.View(timebase=fs.Timebase(anchor=anchor))  # anchor: see foxglove_scene.Timebase
        self.lock = threading.Lock()
        self.counts = {"state": 0, "event": 0, "unreadable": 0, "errors": 0}
        self.last_error: str | None = None

    def set_build(self, build) -> None:
        with self.lock:
            self.build = build

    def telemetry(self, doc: dict) -> None:
        with self.lock:
            outs, self.view = self._fs.telemetry_messages(self.view, doc, self.build, self.scene_hz)
            self._log(outs)
            self.counts["state"] += 1

    def event(self, doc: dict) -> None:
        with self.lock:
            outs, self.view = self._fs.event_messages(self.view, doc)
            self._log(outs)
            self.counts["event"] += 1

    def _log(self, outs) -> None:
        for o in outs:
            self.channels[o.topic].log(o.message, log_time=o.log_time)

    def on_sample(self, key: str, raw: bytes) -> None:
        """A zenoh sample of amr/R/state, amr/R/event or amr/R/config; bad payloads are counted, never raised."""
        kind = key.rsplit("/", 1)[-1]
        try:
            doc = payloads.loads(raw, key)
        except payloads.PayloadError:
            with self.lock:
                self.counts["unreadable"] += 1
            return
        try:
            if kind == "state":
                self.telemetry(doc)
            elif kind == "event":
                self.event(doc)
            elif kind == "config":
                b = build_from_doc(doc)
                if b is not None:
                    self.set_build(b)
        except Exception as e:  # a bad document must not end the view: count it and keep serving
            with self.lock:
                self.counts["errors"] += 1
                self.last_error = f"{type(e).__name__}: {e}"

    def summary(self) -> str:
        c = self.counts
        s = f"{c['state']} telemetry, {c['event']} events"
        if c["unreadable"]:
            s += f", {c['unreadable']} unreadable samples skipped"
        if c["errors"]:
            s += f", {c['errors']} documents not drawn (last: {self.last_error})"
        return s


def build_from_doc(doc) -> object | None:
    """A Build from the daemon's config document ({"build": ...} or the build itself), or None."""
    from amrd.config import ConfigError, parse_build

    if not isinstance(doc, dict):
        return None
    b = doc.get("build") if isinstance(doc.get("build"), dict) else doc
    try:
        return parse_build(b, source="the daemon's config")
    except ConfigError:
        return None


def _initial_build(link: Link, build_arg: str | None, err, verb: str):
    """--build, else the daemon's cmd/config reply, else None (the view waits for amr/R/config)."""
    from amrd.config import ConfigError, load_build

    if build_arg:
        try:
            return load_build(build_arg), None
        except ConfigError as e:
            raise CtlError(f"{verb}: {e}", EXIT_USAGE) from None
    try:
        doc = link.command("config")
    except CtlError as e:
        print(f"{verb}: no daemon config yet ({e}); the body is drawn once amr/{link.target.robot}/config arrives",
              file=err)
        return None, None
    return build_from_doc(doc), doc


def _wait(duration: float | None) -> None:
    """Until `duration` seconds have passed, or Ctrl-C / SIGTERM (KeyboardInterrupt)."""
    t_end = None if duration is None else time.monotonic() + duration
    try:
        while t_end is None or time.monotonic() < t_end:
            time.sleep(0.1 if t_end is None else max(0.0, min(0.1, t_end - time.monotonic())))
    except KeyboardInterrupt:
        pass


SCENE_HZ = 10.0  # the live view's default scene rate (the other topics carry every telemetry document)


def run_foxglove(link: Link, host: str, port: int, duration: float | None, build_arg: str | None, out, err,
                 scene_hz: float | None = SCENE_HZ) -> int:
    """`amrctl foxglove`: telemetry and events of the daemon, served live on a Foxglove WebSocket, with the
    operator's verbs as services and the build as read-only parameters (amrd.ctl.foxglove_ops)."""
    foxglove = require_foxglove("amrctl foxglove")
    from foxglove.websocket import Capability

    from . import foxglove_ops as ops

    build, doc = _initial_build(link, build_arg, err, "foxglove")
    ctx = foxglove.Context()
    sink = FoxgloveSink(ctx, build, link.target.robot, scene_hz=scene_hz)
    bdoc = doc.get("build", doc) if isinstance(doc, dict) else None
    if bdoc is None and build is not None:
        from amrd.config import as_dict

        bdoc = as_dict(build)
    params = ops.build_parameters(bdoc)
    try:
        server = foxglove.start_server(name=f"amrd {link.target.robot}", host=host, port=port, context=ctx,
                                       capabilities=[Capability.Services, Capability.Parameters],
                                       supported_encodings=["json"], services=ops.services(link),
                                       server_listener=ops.listener(params))
    except Exception as e:  # the SDK raises its own error types (address in use, bad host)
        raise CtlError(f"foxglove: cannot listen on {host}:{port}: {e}; choose another --port or --host",
                       EXIT_ERR) from None
    try:
        print(f"serving amr/{link.target.robot} (amrd at {link.target.where()}) on ws://{host}:{server.port} "
              f"(Foxglove: open connection, Foxglove WebSocket; layout docs/foxglove-layout.json)", file=out)
        if hasattr(out, "flush"):
            out.flush()
        for name in ("state", "event", "config"):
            link.subscribe(name, sink.on_sample)
        _wait(duration)
        link.__exit__()  # stop the callbacks before the server goes
    finally:
        server.stop()
    print(f"foxglove: served {sink.summary()}", file=err)
    return 0


class McapFile:
    """An MCAP file written through the Foxglove SDK with the channels of `FoxgloveSink`."""

    def __init__(self, path: str, build=None, robot: str = "amr1", source: str = "amrd", build_doc=None,
                 what: str = "record", anchor: float | None = None):
        foxglove = require_foxglove(source)
        self.path = str(path)
        self.context = foxglove.Context()
        try:
            self.writer = foxglove.open_mcap(self.path, allow_overwrite=True, context=self.context)
        except Exception as e:  # the SDK reports I/O errors with its own types
            raise CtlError(f"{what}: cannot write {self.path}: {e}", EXIT_ERR) from None
        self.sink = FoxgloveSink(self.context, build, robot, anchor)
        when = ("the daemon's virtual UNIX time t_wall, shifted to start at the UNIX time the file was written"
                if anchor is not None else "the daemon's UNIX time t_wall (UTC)")
        self.writer.write_metadata("amrd", {
            "robot": robot, "source": source, "build": getattr(build, "name", "") or "",
            "time": f"log time = {when}; the telemetry's t (seconds since the daemon opened) is in "
                    "/amr/telemetry"})
        if build_doc is not None:
            self.attach_build(build_doc)

    def attach_build(self, doc) -> None:
        self.writer.attach(log_time=0, create_time=time.time_ns(), name="build.json", media_type="application/json",
                           data=json.dumps(doc, default=str).encode("utf-8"))

    def close(self) -> None:
        self.writer.close()


def run_record_mcap(link: Link, path: str, duration: float | None, build_arg: str | None, err) -> int:
    """`amrctl record --format mcap`: the channels of the live view, written to an MCAP file."""
    require_foxglove("amrctl record --format mcap")
    build, doc = _initial_build(link, build_arg, err, "record")
    f = McapFile(path, build, link.target.robot, source="amrctl record", build_doc=doc)
    try:
        for name in ("state", "event", "config"):
            link.subscribe(name, f.sink.on_sample)
        _wait(duration)
        link.__exit__()  # stop the callbacks before the file closes
    finally:
        f.close()
    print(f"recorded {f.sink.summary()} to {path}", file=err)
    return 0
