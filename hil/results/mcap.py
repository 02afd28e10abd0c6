"""`amr-hil run --report DIR` also writes DIR/<scenario>_<controller>.mcap: the daemon's telemetry and events
of the run on the channels of `amrctl foxglove` (amrd.ctl.foxglove_scene), with the same timestamps (the
daemon's UNIX time t_wall; a lock-step run's virtual wall clock is anchored at the UNIX time the file is
written, so its log times are UTC and advance with the run's virtual time), so the file opens in Foxglove like the live view.

The runner hands every telemetry document it records to `tap` (lock-step: every tick, pre-roll included;
real time: the latest one received at each SYNC, repeats dropped by seq); the daemon's events are taken
from `daemon.events` at the same moments, each before the telemetry of its tick. The file is streamed, so
memory stays bounded; soak runs write none. Without the Foxglove SDK the run goes on and `close` says so.
The file is durable as it goes (amrd.ctl.foxglove_io.McapFile: chunks closed and synced once a second);
a write error (a full disk) ends the recording, never the run: `close` reports it in one line.
"""
from __future__ import annotations

import time
from pathlib import Path
from amrd.build.config import as_dict
from amrd.ctl.foxglove_io import McapFile


class _Tap:
    def __init__(self, run):

        out = Path(run.o.report_dir)
        out.mkdir(parents=True, exist_ok=True)
        self.path = out / f"{run.sc.name}_{run.build.controller}.mcap"
        robot = run.build.zenoh.robot
        virtual = bool(getattr(getattr(run.daemon, "wall", None), "virtual", False))
        self.file = McapFile(str(self.path), run.build, robot, source="amr-hil run", build_doc=as_dict(run.build),
                             what="--report", anchor=time.time() if virtual else None)
        self.last_seq = None
        self.last_event = None
        self.ended: str | None = None  # why the recording ended early (a write error)

    def events(self, daemon) -> None:
        evs = list(getattr(daemon, "events", ()))
        start = 0
        if self.last_event is not None:
            for i in range(len(evs) - 1, -1, -1):
                if evs[i] is self.last_event:
                    start = i + 1
                    break
        for e in evs[start:]:
            self.file.sink.event(e)
        if evs:
            self.last_event = evs[-1]

    def telemetry(self, doc) -> None:
        if isinstance(doc, dict) and doc.get("seq") != self.last_seq:
            self.last_seq = doc.get("seq")
            self.file.sink.telemetry(doc)


def tap(run, doc) -> None:
    """The runner's one call, with the telemetry document it is recording (or None)."""
    if not run.o.report_dir or run.o.soak:
        return
    t = run.__dict__.get("_foxglove_tap")
    if t is None:
        from amrd.ctl.link import CtlError

        try:
            t = _Tap(run)
        except CtlError as e:
            t = str(e)  # the reason, reported by close()
        run._foxglove_tap = t
    if isinstance(t, str) or t.ended is not None:
        return
    try:
        t.events(run.daemon)
        t.telemetry(doc)
        t.file.tick()
        why = t.file.error
    except Exception as e:  # the recorder never takes the run down
        why = f"{type(e).__name__}: {e}"
    if why is not None:
        t.ended = f"recording ended: cannot write {t.path}: {why} (the file holds what came before)"
        t.file.close()


def close(run) -> tuple[Path | None, str | None]:
    """Finish the file: the events and the telemetry the daemon sent while closing.
    -> (path or None, None or why there is none / why it ended early)."""
    t = run.__dict__.get("_foxglove_tap")
    if t is None:
        return None, None
    if isinstance(t, str):
        return None, t
    if t.ended is not None:
        run._foxglove_tap = None
        return t.path, t.ended
    t.events(run.daemon)
    t.telemetry(getattr(run.daemon, "last_telemetry", None))
    t.file.close()
    run._foxglove_tap = None
    return t.path, None
