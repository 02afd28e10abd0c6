"""The pose source's clock against the daemon's: the offset estimated from the stamps, so that a mocap
host whose clock is not synchronised neither blocks the robot nor lets an old pose in.

    pc = PoseClock(window_s, skew_s, max_offset_s, timeout_s)
    pc.offer(stamp, now, wall, running)   # a new sample: r = U(now) - stamp, learnt if consistent
    pc.source_now(now, wall)          # the daemon's now on the source's clock: what a stamp's age is judged by
    pc.refusal()                      # PoseVerdict when the offset is beyond safety.pose_clock_offset_max_s

Time scales. `now` is the daemon's monotonic clock; U(now) = u0 + now its UNIX time, u0 = wall - now
read once, at the first sample: a later step of the wall clock (NTP, `date -s`) changes nothing here.
For each new sample r = U(now) - stamp = θ + delay, θ the offset of the source's clock (positive: the
source is behind), delay >= 0 its transport. θ̂ = min r over the last `window_s` (the fastest delivery
of the window: robust to jitter, a late sample never raises it), the spread max r - min r.

Within half of `skew_s` the clocks are taken as synchronised (nothing is corrected: ages are the true
ones); beyond it the excess is the offset applied, θ_a = θ̂ - clamp(θ̂, -skew_s/2, skew_s/2). A sample's
age is then U(now) - θ_a - stamp: for a source 2 s ahead or behind, the delay beyond the window's fastest
± skew_s/2, inside the guard's allowance [-skew_s, timeout + skew_s]. An |θ̂| beyond `max_offset_s` is
refused outright, as a stale (source behind) or future (ahead) stamp naming the clock: a clock that far off
is a misconfiguration, and a 30 s old replay or a 1970 stamp is not an offset to learn.

Which samples are learnt (`offer`): the first one; then those consistent with the estimate, r within
[θ̂ - timeout_s, θ̂ + timeout_s + skew_s] (a faster delivery lowers θ̂ at once, jitter rides in the
band); a sample outside it (a replay with older stamps, a burst of future ones, a stepped source clock)
is not learnt, so it is judged stale or future by the current estimate and cannot drag it. Only when
nothing consistent has come for a whole window while the robot is not RUNNING is the new level taken
(`reacquired`): a mocap whose clock was stepped is followed within window_s once the robot stands still.
A level that rests on one sample is not confirmed yet: while not RUNNING, a faster delivery below its band
replaces it at once (`first_replaced`). r = θ + delay with delay >= 0, so the lower r is the tighter bound;
a first sample that waited (a source's first put after its session opened, a start-up stall: seen as
2.2 s) would otherwise make every fresh pose a "future" one for a whole window, refusing the start.
At least the newest sample stays in the window: silence keeps the last estimate. Pure: times passed in.
"""
from __future__ import annotations

import collections
import math

from amrd.runtime.safety import PoseVerdict


class PoseClock:
    def __init__(self, window_s: float, skew_s: float, max_offset_s: float, timeout_s: float = 0.2):
        self.window_s, self.skew_s, self.max_offset_s = float(window_s), float(skew_s), float(max_offset_s)
        self.timeout_s = float(timeout_s)
        self.t_learnt = -math.inf  # clock time of the last sample learnt
        self.reacquired = 0  # times a new level was taken after a window of inconsistent samples
        self.u0: float | None = None  # U(now) = u0 + now
        self._all: collections.deque = collections.deque()  # (now, r) of the window, oldest first
        self._lo: collections.deque = collections.deque()  # ascending r: the window's minimum first
        self._hi: collections.deque = collections.deque()  # descending r: the window's maximum first
        self.learnt = 0  # samples observed
        self._level_n = 0  # samples learnt at the current level (1: not confirmed by a second one yet)
        self.first_replaced = 0  # unconfirmed levels replaced by a faster delivery

    def daemon_time(self, now: float, wall: float) -> float:
        """U(now): the daemon's UNIX time, from its monotonic clock (u0 taken once, from `wall`)."""
        if self.u0 is None:
            self.u0 = wall - now
        return self.u0 + now

    def offer(self, stamp: float, now: float, wall: float, running: bool) -> bool:
        """A new sample's stamp; learnt when consistent with the estimate (see above). -> learnt?"""
        r = self.daemon_time(now, wall) - stamp
        if not math.isfinite(r):
            return False
        th = self.offset
        if th is not None and not th - self.timeout_s <= r <= th + self.timeout_s + self.skew_s:
            unconfirmed = self._level_n < 2 and r < th and not running
            if not unconfirmed and (running or now - self.t_learnt < self.window_s):
                return False
            self._all.clear()
            self._lo.clear()
            self._hi.clear()
            self._level_n = 0
            if unconfirmed:
                self.first_replaced += 1
            else:
                self.reacquired += 1
        self._level_n += 1
        self.observe(r, now)
        self.t_learnt = now
        return True

    def observe(self, r: float, now: float) -> None:
        """r = U(now) - stamp into the window."""
        self.learnt += 1
        self._all.append((now, r))
        while self._lo and self._lo[-1][1] >= r:
            self._lo.pop()
        self._lo.append((now, r))
        while self._hi and self._hi[-1][1] <= r:
            self._hi.pop()
        self._hi.append((now, r))
        horizon = now - self.window_s
        while len(self._all) > 1 and self._all[0][0] < horizon:  # the newest sample always stays
            t_old = self._all.popleft()[0]
            for q in (self._lo, self._hi):
                while q and q[0][0] <= t_old and len(q) > 1:
                    q.popleft()

    @property
    def offset(self) -> float | None:
        """θ̂ [s]: the source's clock behind the daemon's (negative: ahead), None before any sample."""
        return self._lo[0][1] if self._lo else None

    @property
    def spread(self) -> float | None:
        """max r - min r over the window [s]: the delivery jitter the estimate rides on."""
        return self._hi[0][1] - self._lo[0][1] if self._lo else None

    @property
    def applied(self) -> float:
        """θ_a [s]: the part of θ̂ beyond the skew allowance (0 for synchronised clocks)."""
        th = self.offset
        if th is None or abs(th) > self.max_offset_s:
            return 0.0
        half = 0.5 * self.skew_s
        return th - max(-half, min(half, th))

    def source_now(self, now: float, wall: float) -> float:
        """The daemon's now on the source's clock (UNIX seconds): a stamp's age is this minus the stamp."""
        return self.daemon_time(now, wall) - self.applied

    def refusal(self) -> PoseVerdict | None:
        """A verdict refusing every sample while |θ̂| > max_offset_s, else None."""
        th = self.offset
        if th is None or abs(th) <= self.max_offset_s:
            return None
        side, kind = ("behind", "stale_stamp") if th > 0 else ("ahead of", "future_stamp")
        return PoseVerdict(False, f"pose stamps {abs(th):.3f} s {side} the robot's clock (> safety."
                                  f"pose_clock_offset_max_s {self.max_offset_s:g} s): check the mocap host's clock "
                                  f"synchronisation (chrony/PTP)", kind, th)

    def report(self) -> dict:
        """For telemetry and status: {offset_s, spread_s, applied_s, samples, window_s, reacquired, first_replaced}."""
        f = (lambda x: None if x is None or not math.isfinite(x) else round(float(x), 6))
        return {"offset_s": f(self.offset), "spread_s": f(self.spread), "applied_s": f(self.applied),
                "samples": len(self._all), "window_s": self.window_s, "reacquired": self.reacquired,
                "first_replaced": self.first_replaced}
