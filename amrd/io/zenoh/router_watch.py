"""Which zenoh routers the daemon's session is connected to, and the events a change makes.

zenoh itself keeps the session's connection to its routers: a client re-opens one of its `connect`
endpoints (the first that answers: failover), a peer retries each of them, and both re-declare their
subscribers, queryables and liveliness tokens on the new transport (docs/fleet.md §Router loss). This
module only watches: `RouterWatch.update(up, zid, now)` is fed by zenoh's transport events (a router
transport opened or closed) and returns the events to report, so the decision is a function of
(state, input) without zenoh:

  router_lost       the last router transport closed: the control room is cut off (telemetry, events,
                    commands); the loop goes on with the local links (CAN, a mocap connected directly)
  router_connected  a router transport opened after a loss (reconnect or failover), with the outage
  router_changed    a router transport opened or closed while another one stays up (informational)

The first connection at start-up is not an event (there was no loss).
"""
from __future__ import annotations

from dataclasses import dataclass, field


@dataclass
class RouterWatch:
    routers: set = field(default_factory=set)  # zids of the routers connected now
    lost_at: float | None = None  # when the last router went away (None: connected, or never lost)
    ever_connected: bool = False
    losses: int = 0
    reconnects: int = 0

    @property
    def connected(self) -> bool:
        return bool(self.routers)

    def update(self, up: bool, zid: str, now: float) -> list[tuple[str, str, dict]]:
        """A router transport `zid` opened (`up`) or closed at `now` -> [(kind, msg, detail)]."""
        before = set(self.routers)
        if up:
            self.routers.add(zid)
        else:
            self.routers.discard(zid)
        if self.routers == before:
            return []
        n = len(self.routers)
        detail = {"router": zid, "routers": sorted(self.routers)}
        if not self.routers:
            self.losses += 1
            self.lost_at = now
            return [("router_lost", f"zenoh router {zid} lost: no router connected; the control loop goes on "
                                    f"with its local links, zenoh reconnects", {**detail, "losses": self.losses})]
        if not before and self.ever_connected:
            outage = None if self.lost_at is None else max(0.0, now - self.lost_at)
            self.reconnects += 1
            self.lost_at = None
            return [("router_connected", f"zenoh router {zid} connected" +
                     (f" after {outage:.3f} s without a router" if outage is not None else ""),
                     {**detail, "outage_s": outage, "reconnects": self.reconnects})]
        first = not before
        self.ever_connected = True
        if first:
            return []
        return [("router_changed", f"zenoh router {zid} {'connected' if up else 'lost'}; {n} router(s) connected",
                 detail)]
