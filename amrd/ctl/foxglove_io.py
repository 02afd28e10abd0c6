"""The Foxglove side of amrctl: `amrctl foxglove` (a live WebSocket server) and `amrctl record --format mcap`,
and the MCAP writer the HIL report uses. The messages come from `foxglove_scene` (pure); here they are only
logged on the channels of one `foxglove.Context`, whose sink is the WebSocket server or the MCAP file.

The Foxglove SDK is the optional extra `amrd[foxglove]`: it is imported when one of these runs, never by
the daemon.
"""
from __future__ import annotations

import json
import logging
import threading
import time

from amrd import payloads

from amrd.ctl.link import EXIT_ERR, EXIT_USAGE, CtlError, Link
from amrd.ctl.recfile import SYNC_EVERY_S, RecordFile, describe_oserror
from amrd.build.config import ConfigError, parse_build
from amrd.ctl import foxglove_ops as ops

EXTRA_HINT = "pip install 'amrd[foxglove]'"


def require_foxglove(what: str):
    """The foxglove module, or CtlError naming the extra to install."""
    try:
        import foxglove  # noqa: F401
        from amrd.ctl import foxglove_scene  # noqa: F401  (imports foxglove.messages)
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

        from amrd.ctl import foxglove_scene as fs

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

    if not isinstance(doc, dict):
        return None
    b = doc.get("build") if isinstance(doc.get("build"), dict) else doc
    try:
        return parse_build(b, source="the daemon's config")
    except ConfigError:
        return None


def _initial_build(link: Link, build_arg: str | None, err, verb: str):
    """--build, else the daemon's cmd/config reply, else None (the view waits for amr/R/config)."""
    from amrd.build.config import ConfigError, load_build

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


def _wait(duration: float | None, every=None, ended=None) -> None:
    """Until `duration` seconds have passed, Ctrl-C / SIGTERM (KeyboardInterrupt) or `ended()`;
    `every()` is called every 0.1 s (a recording's flush)."""
    t_end = None if duration is None else time.monotonic() + duration
    try:
        while t_end is None or time.monotonic() < t_end:
            time.sleep(0.1 if t_end is None else max(0.0, min(0.1, t_end - time.monotonic())))
            if every is not None:
                every()
            if ended is not None and ended():
                break
    except KeyboardInterrupt:
        pass


SCENE_HZ = 10.0  # the live view's default scene rate (the other topics carry every telemetry document)


def run_foxglove(link: Link, host: str, port: int, duration: float | None, build_arg: str | None, out, err,
                 scene_hz: float | None = SCENE_HZ) -> int:
    """`amrctl foxglove`: telemetry and events of the daemon, served live on a Foxglove WebSocket, with the
    operator's verbs as services and the build as read-only parameters (amrd.ctl.foxglove_ops)."""
    foxglove = require_foxglove("amrctl foxglove")
    from foxglove.websocket import Capability


    build, doc = _initial_build(link, build_arg, err, "foxglove")
    ctx = foxglove.Context()
    sink = FoxgloveSink(ctx, build, link.target.robot, scene_hz=scene_hz)
    bdoc = doc.get("build", doc) if isinstance(doc, dict) else None
    if bdoc is None and build is not None:
        from amrd.build.config import as_dict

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


def quiet_sdk_log() -> None:
    """After a failed write the Foxglove SDK logs (Python logger `foxglove`) each message it can no longer
    write and its failed close: the recorder reports the failure in one line, so the logger's records go
    to a NullHandler from then on and not on to the root logger or stderr."""
    lg = logging.getLogger("foxglove")
    if not any(isinstance(h, logging.NullHandler) for h in lg.handlers):
        lg.addHandler(logging.NullHandler())
    lg.propagate = False


class McapFile:
    """An MCAP file written through the Foxglove SDK with the channels of `FoxgloveSink`.

    Durable as it goes: the chunks are small (CHUNK_BYTES) and `tick()` closes the current one at least
    once a second (`SYNC_EVERY_S`) and syncs the file, so a recorder killed or cut by a power loss
    leaves every finished chunk readable by the `mcap` stream reader (amrd.ctl.recfile.read_mcap). The
    first write error (a full disk) ends the file: `error` says why, later messages are dropped."""

    CHUNK_BYTES = 64 * 1024

    def __init__(self, path: str, build=None, robot: str = "amr1", source: str = "amrd", build_doc=None,
                 what: str = "record", anchor: float | None = None):
        foxglove = require_foxglove(source)
        from foxglove.mcap import MCAPWriteOptions

        self.path = str(path)
        self.context = foxglove.Context()
        try:
            self.file = RecordFile(self.path, on_error=quiet_sdk_log)
        except OSError as e:
            raise CtlError(f"{what}: cannot write {self.path}: {describe_oserror(e)}", EXIT_ERR) from None
        try:
            self.writer = foxglove.open_mcap(self.file, context=self.context,
                                             writer_options=MCAPWriteOptions(chunk_size=self.CHUNK_BYTES))
        except Exception as e:  # the SDK reports I/O errors with its own types
            self.file.close()
            raise CtlError(f"{what}: cannot write {self.path}: {self.file.error or e}", EXIT_ERR) from None
        self.t_flush = time.monotonic()
        self.sink = FoxgloveSink(self.context, build, robot, anchor)
        when = ("the daemon's virtual UNIX time t_wall, shifted to start at the UNIX time the file was written"
                if anchor is not None else "the daemon's UNIX time t_wall (UTC)")
        try:
            self.writer.write_metadata("amrd", {
                "robot": robot, "source": source, "build": getattr(build, "name", "") or "",
                "time": f"log time = {when}; the telemetry's t (seconds since the daemon opened) is in "
                        "/amr/telemetry"})
            if build_doc is not None:
                self.attach_build(build_doc)
            self.writer.flush()  # the header on disk now: a disk already full is told at once
        except Exception as e:  # a full disk from the start
            why = self.file.error or str(e)
            self.close()
            raise CtlError(f"{what}: cannot write {self.path}: {why}", EXIT_ERR) from None

    def attach_build(self, doc) -> None:
        self.writer.attach(log_time=0, create_time=time.time_ns(), name="build.json", media_type="application/json",
                           data=json.dumps(doc, default=str).encode("utf-8"))

    @property
    def error(self) -> str | None:
        """Why the file ended early (a write error), or None."""
        return self.file.error

    def tick(self, now: float | None = None) -> None:
        """At least once a second: finish the current chunk and sync the file (a no-op in between)."""
        now = time.monotonic() if now is None else now
        if now - self.t_flush < SYNC_EVERY_S or self.file.error is not None:
            return
        self.t_flush = now
        with self.sink.lock:
            try:
                self.writer.flush()
            except Exception:  # the file's own error is kept in self.file.error
                pass
        self.file.sync(force=True)

    def close(self) -> None:
        try:
            self.writer.close()
        except Exception:  # a full disk: the summary cannot be written; the chunks before it are readable
            pass
        self.writer = None  # dropped now, not at exit (a failed writer's drop logs through `foxglove`)
        self.file.close()


def run_record_mcap(link: Link, path: str, duration: float | None, build_arg: str | None, err) -> int:
    """`amrctl record --format mcap`: the channels of the live view, written to an MCAP file."""
    require_foxglove("amrctl record --format mcap")
    build, doc = _initial_build(link, build_arg, err, "record")
    f = McapFile(path, build, link.target.robot, source="amrctl record", build_doc=doc)
    try:
        for name in ("state", "event", "config"):
            link.subscribe(name, f.sink.on_sample)
        _wait(duration, f.tick, lambda: f.error is not None)
        link.__exit__()  # stop the callbacks before the file closes
    finally:
        f.close()
    if f.error is not None:
        print(f"record: recording ended: cannot write {path}: {f.error}; kept {f.sink.summary()} "
              f"(read it as a cut file, docs/amrctl.md)", file=err)
        return EXIT_ERR
    print(f"recorded {f.sink.summary()} to {path}", file=err)
    return 0
