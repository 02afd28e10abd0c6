"""Zenoh link: implements the runtime's `NetPort` (key space in docs/design.md §Conventions, payloads in
docs/zenoh-api.md).

Inputs: subscribers on amr/R/pose and amr/R/obstacles parse each sample in zenoh's callback
thread and keep only the latest valid one (a ring of 1: one attribute assignment, atomic under
the GIL; the control thread never takes a lock to read it). Malformed samples are counted
(`counters()`: pose_bad, obstacles_bad, last_error) and reported as events by the daemon.

Outputs: telemetry (amr/R/state), events (amr/R/event) and the build (amr/R/config) are handed to
a publisher thread through a queue; the control thread only enqueues (serialisation and the zenoh
put happen off the control thread; congestion control DROP for telemetry, BLOCK for events). The
daemon's telemetry thread, off the control thread already, encodes and puts its documents itself
(`publish_state_now`: no queue, no second thread woken per document).
Liveliness token amr/R/alive while open. One daemon per robot name: before declaring anything,
`open` asks (liveliness get, bounded by `alive_check_s`) whether another session already holds
amr/R/alive, and refuses to start (`StartRefused`) if so.

Routers: the session's router transports are watched (zenoh's transport events, `router_watch`):
losing the last router and getting one back are events on amr/R/event and in the journal
(`router_lost`, `router_connected`; reported by the link itself, which owns the event publisher, with
the state and daemon time of the last telemetry document) and counters (`routers`, `router_lost`,
`router_reconnects`). zenoh reconnects by itself; nothing here touches the control loop, which keeps
running on its local links (docs/fleet.md).

Commands: one queryable on amr/R/cmd/**. The callback only extracts verb and body and calls the
daemon's entry point, which validates and enqueues; an immediate answer (an error, `status`,
`config`) is replied at once, otherwise the query is handed to a reply thread that waits (bounded)
for the loop to apply the command at its next tick and replies the outcome, or "accepted" if the
loop did not get to it in time. Every query gets exactly one reply.

Real time (`fifo_priority`, the build's realtime.zenoh_fifo_priority; 0 = off): the session is opened
with the calling thread at SCHED_FIFO that priority (amrd.runtime.realtime.threads_started_fifo), so
zenoh's runtime threads inherit it (the receive threads that carry a pose, and the threads they start);
zenoh runtime threads that already existed are set by thread id (`ZENOH_RUNTIME_THREADS`). The pose and
obstacle subscribers are declared the same way: zenoh-python runs a Python callback on a thread of its
own ("pyo3-closure"; renamed amrd-zenoh-pose / -obstacles) started by the declaring thread, so `_on_pose` runs at that priority too. The
queryable and the link's publisher and reply threads keep the caller's own policy (`helper_threads`: the
daemon sets those two with realtime.helper_fifo_priority). `realtime_report` says what was applied and lists
the threads started.
"""
from __future__ import annotations

import collections
import json
import queue
import re
import threading
import time
from concurrent.futures import Future, TimeoutError as FutureTimeout

import zenoh

from amrd.runtime import journal, realtime
from amrd.runtime.intake import obstacle_arrays
from amrd.runtime.ports import Sample, StartRefused
from amrd import payloads as pl
from amrd.io.zenoh.router_watch import RouterWatch
from amrd.io.zenoh.config import open_session

# zenoh 1.x's runtime pools (zenoh-runtime: app, acc(eptor), tx, rx, net), one OS thread name per worker
ZENOH_RUNTIME_THREADS = re.compile(r"^(app|acc|tx|rx|net)-\d+$")


class ZenohLink:
    def __init__(self, config: "zenoh.Config", robot: str, reply_timeout_s: float = 1.0, alive_check_s: float = 1.0,
                 fifo_priority: int = 0):
        self.config = config
        self.fifo_priority = int(fifo_priority)
        self.realtime_report: list[dict] = []
        self.robot = robot
        self.keys = pl.keys(robot)
        self.reply_timeout_s = reply_timeout_s
        self.alive_check_s = alive_check_s
        self.session = None
        self._pose: Sample | None = None
        self._obs: Sample | None = None
        self._n_pose = 0
        self._n_obs = 0
        self._c = {"pose_ok": 0, "pose_bad": 0, "obstacles_ok": 0, "obstacles_bad": 0, "queries": 0,
                   "replies": 0, "published": 0, "publish_dropped": 0, "publish_errors": 0, "routers": 0,
                   "router_lost": 0, "router_reconnects": 0, "last_error": ""}
        self._out: queue.SimpleQueue = queue.SimpleQueue()
        self._replies: queue.SimpleQueue = queue.SimpleQueue()
        self._threads: list[threading.Thread] = []
        self._callbacks: list[tuple[str, threading.Thread]] = []  # zenoh-python's thread per input subscriber
        self._entities = []
        self._token = None
        self._on_command = None
        self._closed = False
        self.max_queue = 1000
        self._queued = 0
        self.routers = RouterWatch()
        self.link_events: collections.deque = collections.deque(maxlen=100)  # the link's own event documents
        self._router_lock = threading.Lock()
        self._last_state = ("", None)  # (state, t) of the last telemetry document enqueued
        self.match_wait_s = 3.0

    # ------------------------------------------------------------ lifecycle
    def open(self, on_command) -> None:
        self._on_command = on_command
        with realtime.threads_started_fifo(self.fifo_priority) as rt:
            self.session = open_session(self.config, _endpoints(self.config, "connect"),
                                        _endpoints(self.config, "listen"))
        if rt["applied"]:
            rt["by_tid"] = realtime.set_fifo_by_name(ZENOH_RUNTIME_THREADS, self.fifo_priority)
        self.realtime_report = [rt]
        s = self.session
        holder = self._alive_holder()
        if holder:
            self.session.close()
            self.session = None
            raise StartRefused(f"another amrd already runs robot {self.robot!r} ({holder} is held on this zenoh "
                               f"network): stop it, or give this daemon another zenoh.robot name")
        self._pub_state = s.declare_publisher(self.keys["state"], congestion_control=zenoh.CongestionControl.DROP)
        self._pub_event = s.declare_publisher(self.keys["event"], congestion_control=zenoh.CongestionControl.BLOCK)
        self._pub_config = s.declare_publisher(self.keys["config"], congestion_control=zenoh.CongestionControl.BLOCK)
        self._entities += [self._pub_state, self._pub_event, self._pub_config]
        with realtime.threads_started_fifo(self.fifo_priority) as rt_in:  # the inputs' callback threads
            for kind, cb in (("pose", self._on_pose), ("obstacles", self._on_obstacles)):
                before = set(threading.enumerate())
                self._entities.append(s.declare_subscriber(self.keys[kind], cb))
                for t in set(threading.enumerate()) - before:  # named for the thread tables (e.g. amrd-zenoh-pose)
                    t.name = f"amrd-zenoh-{kind}"
                    self._callbacks.append((t.name, t))
        rt["threads"] = rt["threads"] + rt_in["threads"]
        self._entities.append(s.declare_queryable(self.keys["cmd"] + "/**", self._on_query))
        self._token = s.liveliness().declare_token(self.keys["alive"])
        self._watch_routers(s)
        for name, target in (("amrd-zenoh-pub", self._publisher_main), ("amrd-zenoh-reply", self._reply_main)):
            t = threading.Thread(target=target, name=name, daemon=True)
            t.start()
            self._threads.append(t)

    def _alive_holder(self) -> str:
        """The key of a liveliness token on amr/R/alive held by another session, or ""."""
        try:
            for r in self.session.liveliness().get(self.keys["alive"], timeout=self.alive_check_s):
                if r.ok is not None:
                    return str(r.ok.key_expr)
        except Exception as e:  # the check itself failing must not hide a start-up problem
            self._c["last_error"] = f"liveliness check: {e}"
        return ""

    def _watch_routers(self, s) -> None:
        """Router transports: the ones open now, then zenoh's open/close events (its callback thread)."""
        try:
            for zid in s.info.routers_zid():
                self._on_router(True, str(zid))
            self._entities.append(s.info.declare_transport_events_listener(self._on_transport))
        except Exception as e:  # an older zenoh without transport events: no router reports, the rest works
            self._c["last_error"] = f"router watch: {type(e).__name__}: {e}"

    def _on_transport(self, event) -> None:
        try:
            tr = event.transport
            if str(tr.whatami).lower() != "router":
                return
            self._on_router(event.kind == zenoh.SampleKind.PUT, str(tr.zid))
        except Exception as e:  # never let anything escape into zenoh
            self._c["last_error"] = f"transport event: {type(e).__name__}: {e}"

    def _on_router(self, up: bool, zid: str) -> None:
        if self._closed:  # closing the session closes its transports: not a loss
            return
        with self._router_lock:
            events = self.routers.update(up, zid, time.monotonic())
            self._c["routers"] = len(self.routers.routers)
            self._c["router_lost"] = self.routers.losses
            self._c["router_reconnects"] = self.routers.reconnects
        for kind, msg, detail in events:
            self._link_event(kind, msg, detail)

    def _link_event(self, kind: str, msg: str, detail: dict) -> None:
        """An event of the link itself, in the daemon's event document (docs/zenoh-api.md): state and t are
        those of the last telemetry document (at most one telemetry period old)."""
        state, t = self._last_state
        doc = {"v": pl.PAYLOAD_VERSION, "t": t, "kind": kind, "msg": msg, "state": state, "detail": detail}
        self.link_events.append({**doc, "mono": time.monotonic()})  # local copy: when (this host's monotonic)
        journal.log_event(kind, msg, state, detail)
        if kind == "router_connected":  # the room's subscriber comes back over the new transport shortly
            threading.Thread(target=self._publish_when_matched, args=(doc,), name="amrd-zenoh-event",
                             daemon=True).start()
        else:
            self._enqueue("event", doc)

    def _publish_when_matched(self, doc: dict) -> None:
        """Enqueue `doc` once amr/R/event has a subscriber again (bounded by `match_wait_s`), so that the control
        room, reconnecting on its own, receives the news of the outage (zenoh does not store past samples)."""
        end = time.monotonic() + self.match_wait_s
        while time.monotonic() < end and not self._closed:
            try:
                if self._pub_event.matching_status.matching:
                    break
            except Exception:
                break
            time.sleep(0.05)
        self._enqueue("event", doc)

    def close(self) -> None:
        """Flush what is queued, then close the session."""
        if self._closed:
            return
        self._closed = True
        self._out.put(None)
        self._replies.put(None)
        for t in self._threads:
            t.join(timeout=3.0)
        if self._token is not None:
            try:
                self._token.undeclare()
            except Exception:
                pass
        for e in self._entities:
            try:
                e.undeclare()
            except Exception:
                pass
        if self.session is not None:
            try:
                self.session.close()
            except Exception:
                pass
            self.session = None

    # ------------------------------------------------------------ inputs (zenoh threads)
    def _on_pose(self, sample) -> None:
        try:
            doc = pl.parse_pose(sample.payload.to_bytes())
        except pl.PayloadError as e:
            self._c["pose_bad"] += 1
            self._c["last_error"] = str(e)
            return
        except Exception as e:  # never let anything escape into zenoh
            self._c["pose_bad"] += 1
            self._c["last_error"] = f"pose: {type(e).__name__}: {e}"
            return
        self._n_pose += 1
        self._c["pose_ok"] += 1
        self._pose = Sample(self._n_pose, doc, time.monotonic())

    def _on_obstacles(self, sample) -> None:
        try:
            doc = pl.parse_obstacles(sample.payload.to_bytes())
            arrays = obstacle_arrays(doc)  # here, not in the tick
        except Exception as e:
            self._c["obstacles_bad"] += 1
            self._c["last_error"] = str(e)
            return
        self._n_obs += 1
        self._c["obstacles_ok"] += 1
        self._obs = Sample(self._n_obs, doc, prepared=arrays)

    def _on_query(self, query) -> None:
        self._c["queries"] += 1
        try:
            key = str(query.key_expr)
            prefix = self.keys["cmd"] + "/"
            verb = key[len(prefix):] if key.startswith(prefix) else ""
            body = query.payload.to_bytes() if query.payload is not None else b""
            res = self._on_command(verb, body)
        except Exception as e:
            res = pl.reply_err(f"internal error: {type(e).__name__}: {e}")
        if isinstance(res, (bytes, bytearray)):
            self._reply(query, bytes(res))
        else:  # (future, accepted reply)
            self._replies.put((query, res[0], res[1], time.monotonic() + self.reply_timeout_s))

    def _reply(self, query, data: bytes) -> None:
        try:
            query.reply(query.key_expr, data)
            self._c["replies"] += 1
        except Exception as e:
            self._c["last_error"] = f"reply failed: {e}"
        finally:
            try:
                query.drop()
            except Exception:
                pass

    def _reply_main(self) -> None:
        while True:
            item = self._replies.get()
            if item is None:
                return
            query, fut, accepted, deadline = item
            try:
                data = fut.result(timeout=max(0.0, deadline - time.monotonic()))
            except FutureTimeout:
                data = accepted
            except Exception as e:
                data = pl.reply_err(f"internal error: {e}")
            self._reply(query, data)

    # ------------------------------------------------------------ outputs
    def _enqueue(self, kind, doc) -> None:
        if self._closed:
            return
        if self._queued > self.max_queue and kind == "state":
            self._c["publish_dropped"] += 1
            return
        self._queued += 1
        self._out.put((kind, doc))

    def publish_state(self, doc: dict) -> None:
        self._last_state = (doc.get("state", ""), doc.get("t"))
        self._enqueue("state", doc)

    def publish_state_now(self, doc: dict) -> None:
        """Telemetry encoded and put on the calling thread, not queued: for a caller that is off the control
        thread already (the daemon's telemetry thread, amrd.runtime.publisher), which saves the publisher
        thread's wake-up per document. Congestion control DROP: the put never waits for the network."""
        self._last_state = (doc.get("state", ""), doc.get("t"))
        if self._closed:
            return
        try:
            self._pub_state.put(pl.dumps(doc))
            self._c["published"] += 1
        except Exception as e:
            self._c["publish_errors"] += 1
            self._c["last_error"] = f"publish state: {e}"

    def publish_event(self, doc: dict) -> None:
        self._enqueue("event", doc)

    def publish_config(self, doc: dict) -> None:
        self._enqueue("config", doc)

    def _publisher_main(self) -> None:
        pubs = {"state": self._pub_state, "event": self._pub_event, "config": self._pub_config}
        while True:
            item = self._out.get()
            if item is None:
                return
            self._queued -= 1
            kind, doc = item
            try:
                pubs[kind].put(pl.dumps(doc))
                self._c["published"] += 1
            except Exception as e:
                self._c["publish_errors"] += 1
                self._c["last_error"] = f"publish {kind}: {e}"

    def latest_pose(self):
        return self._pose

    def latest_obstacles(self):
        return self._obs

    def helper_threads(self) -> list[tuple[str, int]]:
        """The link's own threads that take the interpreter lock (publisher, reply): (name, native id), for the
        daemon's realtime.helper_fifo_priority."""
        return [(t.name, t.native_id) for t in self._threads if t.is_alive() and t.native_id is not None]

    def callback_threads(self) -> list[tuple[str, int]]:
        """The threads zenoh-python runs the pose and obstacle callbacks on (one per subscriber, started when it
        is declared; each takes the interpreter lock per sample): (name, native id), for the daemon's
        realtime.helper_cpus. Their policy is zenoh_fifo_priority's, not helper_fifo_priority's."""
        return [(name, t.native_id) for name, t in self._callbacks if t.is_alive() and t.native_id is not None]

    def counters(self) -> dict:
        return dict(self._c)


def _endpoints(conf, which: str) -> list[str]:
    """The config's connect/listen endpoints as a list (zenoh allows a per-mode map too)."""
    try:
        v = json.loads(conf.get_json(f"{which}/endpoints"))
    except Exception:
        return []
    if isinstance(v, dict):
        v = [e for eps in v.values() for e in (eps or [])]
    return [str(e) for e in v or []]
