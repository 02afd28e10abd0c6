"""Zenoh link: implements the runtime's `NetPort` (key space in docs/design.md §Conventions, payloads in
docs/zenoh-api.md).

Inputs: subscribers on amr/R/pose and amr/R/obstacles parse each sample in zenoh's callback
thread and keep only the latest valid one (a ring of 1: one attribute assignment, atomic under
the GIL; the control thread never takes a lock to read it). Malformed samples are counted
(`counters()`: pose_bad, obstacles_bad, last_error) and reported as events by the daemon.

Outputs: telemetry (amr/R/state), events (amr/R/event) and the build (amr/R/config) are handed to
a publisher thread through a queue; the control thread only enqueues (serialisation and the zenoh
put happen off the control thread; congestion control DROP for telemetry, BLOCK for events).
Liveliness token amr/R/alive while open. One daemon per robot name: before declaring anything,
`open` asks (liveliness get, bounded by `alive_check_s`) whether another session already holds
amr/R/alive, and refuses to start (`StartRefused`) if so.

Commands: one queryable on amr/R/cmd/**. The callback only extracts verb and body and calls the
daemon's entry point, which validates and enqueues; an immediate answer (an error, `status`,
`config`) is replied at once, otherwise the query is handed to a reply thread that waits (bounded)
for the loop to apply the command at its next tick and replies the outcome, or "accepted" if the
loop did not get to it in time. Every query gets exactly one reply.
"""
from __future__ import annotations

import json
import queue
import threading
import time
from concurrent.futures import Future, TimeoutError as FutureTimeout

import zenoh

from ..runtime.ports import Sample, StartRefused
from .. import payloads as pl
from .zenoh_config import open_session


class ZenohLink:
    def __init__(self, config: "zenoh.Config", robot: str, reply_timeout_s: float = 1.0, alive_check_s: float = 1.0):
        self.config = config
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
                   "replies": 0, "published": 0, "publish_dropped": 0, "publish_errors": 0, "last_error": ""}
        self._out: queue.SimpleQueue = queue.SimpleQueue()
        self._replies: queue.SimpleQueue = queue.SimpleQueue()
        self._threads: list[threading.Thread] = []
        self._entities = []
        self._token = None
        self._on_command = None
        self._closed = False
        self.max_queue = 1000
        self._queued = 0

    # ------------------------------------------------------------ lifecycle
    def open(self, on_command) -> None:
        self._on_command = on_command
        self.session = open_session(self.config, _endpoints(self.config, "connect"), _endpoints(self.config, "listen"))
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
        self._entities.append(s.declare_subscriber(self.keys["pose"], self._on_pose))
        self._entities.append(s.declare_subscriber(self.keys["obstacles"], self._on_obstacles))
        self._entities.append(s.declare_queryable(self.keys["cmd"] + "/**", self._on_query))
        self._token = s.liveliness().declare_token(self.keys["alive"])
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
        except Exception as e:
            self._c["obstacles_bad"] += 1
            self._c["last_error"] = str(e)
            return
        self._n_obs += 1
        self._c["obstacles_ok"] += 1
        self._obs = Sample(self._n_obs, doc)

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
        self._enqueue("state", doc)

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
