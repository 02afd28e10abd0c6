"""Timing where the servos feel it: the virtual nodes with two clocks of their own.

  sync_interval_us  the interval between two Syncs as the nodes receive them (the servo's control period)
  command_age_us    at each Sync, per node, the age of the command it applies: Sync receipt - receipt of
                    that command (a command that missed its Sync is applied one Sync later, an age of a
                    period or more; a node that kept its previous command counts that one's age)
  sync_age_us       at each Sync that completes a tick, how long it waited before the nodes acted on it:
                    time.time() then - the frame's stamp (the sender's wall time on the cross-process bus, the
                    kernel's receipt on SocketCAN); a nodes' process that falls behind its Syncs shows here

  lag_intervals     [[t0, t1], ...] (time.monotonic(), merged, at most MAX_LAGS): the spans in which a Sync waited
                    more than two periods before the nodes acted on it, t0 its send, t1 when they acted: the rig's
                    own witness of its nodes falling behind (hil.results.attribution: a feedback fault of the
                    daemon inside one is the rig's, `rig_behind`)

The first two on the nodes' own `now` (time.monotonic() in real time), the time at which `handle` is given the frame.
`TimedNodes` is `VirtualNodes` plus these rings; nothing changes in what the nodes do.
"""
from __future__ import annotations

import time

import firmware_protocol as fp

from hil.world.nodes import VirtualNodes
from hil.world.rings import resident_ring

RING = 65536
MAX_LAGS = 1000  # lag intervals kept (merged: a nodes' process behind for a while is one)


class TimedNodes(VirtualNodes):
    def __init__(self, *a, **kw):
        super().__init__(*a, **kw)
        self.sync_interval = resident_ring(RING)  # resident now, not page by page over a soak's first minutes
        self.command_age = resident_ring(RING)
        self.sync_age = resident_ring(RING)
        self._cmd_index = {fp.COMMAND_BASE | (nid & fp.NODE_ID_MASK): i for i, nid in enumerate(self.ids)}
        self._pending_rx = [None] * len(self.ids)  # receipt of the command waiting for the next Sync
        self._applied_rx = [None] * len(self.ids)  # receipt of the command being applied
        self._commanded = False  # a command has been received (before it, no node has an age to count)
        self._last_sync = None
        self._sync_id = self.proto.SYNC_ID
        self.lag_s = 2.0 / float(self.build.rate_hz)  # a Sync this old when acted on: the nodes are behind
        self.lags: list = []  # [t0, t1] (time.monotonic())

    def handle(self, msg, now: float) -> bool:
        i = self._cmd_index.get(msg.arbitration_id)
        if i is not None and not msg.is_error_frame:
            self._pending_rx[i] = now
            self._commanded = True
        wall = time.time() if msg.arbitration_id == self._sync_id else 0.0
        is_sync = super().handle(msg, now)
        if is_sync:
            if self._last_sync is not None:
                self.sync_interval.add(now - self._last_sync)
            self._last_sync = now
            if msg.timestamp:
                age = max(0.0, wall - msg.timestamp)
                self.sync_age.add(age)
                if age > self.lag_s:
                    self._lagged(age)
            for k in range(len(self.ids) if self._commanded else 0):
                if self._pending_rx[k] is not None:
                    self._applied_rx[k], self._pending_rx[k] = self._pending_rx[k], None
                if self._applied_rx[k] is not None:
                    self.command_age.add(now - self._applied_rx[k])
        return is_sync

    def _lagged(self, age: float) -> None:
        t1 = time.monotonic()
        t0 = t1 - age
        lags = self.lags
        if lags and t0 <= lags[-1][1] + self.lag_s:
            lags[-1][1] = t1
        elif len(lags) < MAX_LAGS:
            lags.append([t0, t1])

    def timing(self) -> dict:
        return {"sync_interval_us": self.sync_interval.stats(1e6), "command_age_us": self.command_age.stats(1e6),
                "sync_age_us": self.sync_age.stats(1e6), "lag_intervals": [list(x) for x in self.lags]}

    def clear_timing(self) -> None:
        self.sync_interval.clear()
        self.command_age.clear()
        self.sync_age.clear()
        self.lags.clear()
