"""A robot on several CAN buses as one python-can bus: MultiBus.

Owns: send() by the wiring (firmware_protocol.routing: a node's frames on its node's bus; Sync, the FD
SyncCommand, EStop, Reset_All on every bus; the FD CommandHigh only on the buses with nodes 9..16), recv()
merging the buses (round-robin, so a flooded bus does not starve the others; bounded: select() on the
buses' file descriptors where every bus has one, else a poll every POLL_S), `msg.channel` = the bus a
frame came on, and the own echoes of a bus that returns its own frames (dropped here, per bus: one frame
sent on two buses comes back twice, which the link's single echo record could not match). Send errors
name the channel. send_raw() is send() through each bus's transmitter (amrd.io.can.fasttx: no
can.Message where the bus has a faster way), the CAN link's send path for one frame; send_many() the same
for the tick's frames, each bus's frames in one call (fasttx.many_transmitter) in their order. recv_nowait() is the same
round-robin through each bus's fast reader (amrd.io.can.fastrx, chosen once per bus), the CAN link's
receive path. Nothing above changes:
CanLink takes a MultiBus as it takes any python-can bus (amrd/io/can/setup.open_bus returns one when the
build has `can.buses`); its guards (foreign master, bus-off, tx failures, rx overload, the trace) see every
bus's frames with their channel.
"""
from __future__ import annotations

import collections
import functools
import select
import time

import can

from amrd.io.can.bus import bus_may_echo, one_line
from amrd.io.can.fastrx import reader
from amrd.io.can.fasttx import SendManyError, looped_sender, many_transmitter, transmitter

#: the wait between two polls of buses without a file descriptor (python-can's virtual bus)
POLL_S = 0.001
#: own frames remembered per echoing bus (a tick's frames several times over)
ECHO_MEMORY = 256


class MultiBus(can.BusABC):
    """`buses`: (channel name, open python-can bus) per bus, in the order of `router.groups`
    (firmware_protocol.routing.Router). shutdown() shuts every bus down."""

    def __init__(self, buses, router, fd: bool = False, **kwargs):
        self.names = tuple(str(name) for name, _ in buses)
        self.buses = tuple(bus for _, bus in buses)
        if len(self.buses) != len(router.groups) or not self.buses:
            raise ValueError(f"{len(self.buses)} buses for {len(router.groups)} node groups")
        self.router = router
        self.channel_info = "buses " + ", ".join(self.names)
        self.receive_own_messages = False  # echoes are dropped here, per bus
        self._echo = [collections.deque(maxlen=ECHO_MEMORY) if bus_may_echo(b) else None for b in self.buses]
        self._next = 0  # the bus recv() looks at first (round-robin)
        self._takes = None  # per bus, its fast reader (amrd.io.can.fastrx; chosen at the first recv_nowait)
        self._sends = None  # per bus, its transmitter (amrd.io.can.fasttx; chosen at the first send_raw)
        self._manys = None  # per bus, its send_many (amrd.io.can.fasttx; chosen at the first send_many)
        self._plans: dict = {}  # per tuple of frame ids, per bus the indices of the frames it carries
        self.own_echo_frames = 0
        self.tx_errors = dict.fromkeys(self.names, 0)
        if fd:
            self._can_protocol = can.CanProtocol.CAN_FD
        super().__init__(channel=",".join(self.names), **kwargs)

    # ------------------------------------------------------------ send
    def channels_of(self, arbitration_id: int) -> tuple[str, ...]:
        """The channels a frame with this id goes on."""
        return tuple(self.names[i] for i in self.router.route(arbitration_id))

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """On every bus of the frame's route; every bus is tried, then CanOperationError naming the
        channels that failed (or that no bus carries the frame's node)."""
        buses = self.buses
        self._on_route(msg.arbitration_id, msg.data, lambda i: buses[i].send(msg, timeout))

    def send_raw(self, arbitration_id: int, data: bytes, is_fd: bool = False, bitrate_switch: bool = False) -> None:
        """send() of a standard-id data frame without a can.Message (the CAN link's fast send path): each bus's
        own transmitter (amrd.io.can.fasttx, chosen once per bus), the same routing, echo record and errors."""
        sends = self._sends
        if sends is None:
            sends = self._sends = tuple(transmitter(b) for b in self.buses)
        self._on_route(arbitration_id, data, lambda i: sends[i](arbitration_id, data, is_fd, bitrate_switch))

    def send_many(self, frames, is_fd: bool = False, bitrate_switch: bool = False) -> None:
        """send_raw() of every frame [(id, data), ...] with fasttx's send_many contract: each bus's frames in one
        call of its send_many (amrd.io.can.fasttx.many_transmitter, else its transmitter frame by frame), in
        their order (a frame of several buses on each); the echo record and tx_errors per bus as send_raw()
        keeps them; a frame that failed on any bus is a failure whose error names the channels as send_raw()'s."""
        ids = tuple([arb for arb, _ in frames])
        plan = self._plans.get(ids)
        if plan is None:
            plan = self._plan(ids)
        failed = None  # frame index -> {bus index: error text}
        for i, ks, many, echo in plan:
            part = frames if ks is None else [frames[k] for k in ks]
            try:
                many(part, is_fd, bitrate_switch)
            except Exception as e:
                failed = self._bus_failed(i, ks, part, e, failed)
                continue
            if echo is not None:
                echo.extend([(arb, bytes(data)) for arb, data in part])
        if failed:
            raise SendManyError([(k, self._route_error(ids[k], failed[k])) for k in sorted(failed)])

    def _bus_failed(self, i, ks, part, e: Exception, failed):
        """Bus i's send_many of `part` (the frames `ks` of the call; None: all) raised `e`: its failures counted
        and named, the echoes of its frames that went out noted -> `failed` with them."""
        bad = e.failures if isinstance(e, SendManyError) else [(j, e) for j in range(len(part))]
        failed = failed if failed is not None else {}
        if i is None:  # frames no bus carries: send_raw()'s error as is, no bus's count
            for j, err in bad:
                failed.setdefault(ks[j], {})[None] = str(err)
            return failed
        name = self.names[i]
        for j, err in bad:
            self.tx_errors[name] += 1
            failed.setdefault(ks[j] if ks is not None else j, {})[i] = f"{name}: {type(err).__name__}: {one_line(err, 120)}"
        echo = self._echo[i]
        if echo is not None:
            skip = {j for j, _ in bad}
            echo.extend([(arb, bytes(data)) for j, (arb, data) in enumerate(part) if j not in skip])
        return failed

    def _plan(self, ids: tuple) -> tuple:
        """((bus index, indices of the frames with `ids` it carries in order or None for all, its send_many, its
        echo record or None), ...) for the buses with frames; kept per tuple of ids (a build's ticks have one or
        two). A frame no bus carries is a failure of every call with it, as send_raw() fails it."""
        manys = self._manys
        if manys is None:
            manys = self._manys = tuple(many_transmitter(b) or looped_sender(transmitter(b)) for b in self.buses)
        per = [[] for _ in self.buses]
        lost = []
        for k, arb in enumerate(ids):
            route = self.router.route(arb)
            if not route:
                lost.append(k)
            for i in route:
                per[i].append(k)
        plan = tuple((i, None if len(ks) == len(ids) else tuple(ks), manys[i], self._echo[i])
                     for i, ks in enumerate(per) if ks)
        if lost:
            plan += ((None, tuple(lost), self._no_bus, None),)
        if len(self._plans) < 64:
            self._plans[ids] = plan
        return plan

    def _no_bus(self, frames, is_fd: bool = False, bitrate_switch: bool = False) -> None:
        """The send_many of the frames no bus carries: each fails as send_raw() fails it."""
        raise SendManyError([(j, self._no_bus_error(arb)) for j, (arb, _) in enumerate(frames)])

    def _no_bus_error(self, arb: int) -> can.CanOperationError:
        """The error of a frame with id `arb` that no bus of the wiring carries."""
        return can.CanOperationError(f"no bus of can.buses ({', '.join(self.names)}) has a node frame 0x{arb:03X} is for")

    def _route_error(self, arb: int, texts: dict) -> can.CanOperationError:
        """The error send_raw() raises for a frame with id `arb` that failed on the buses of `texts` (None: no bus
        carries it)."""
        if None in texts:
            return can.CanOperationError(texts[None])
        return can.CanOperationError("send failed on " + "; ".join(texts[i] for i in self.router.route(arb) if i in texts))

    def sender_of(self, arbitration_id: int):
        """`tx(arbitration_id, data, is_fd, bitrate_switch)` doing what send_raw() does for frames with this id, chosen
        once per id: a frame of one bus that returns no echo (a node's own frame) through that bus's transmitter
        alone, its failure counted and named as send_raw() names it; any other frame send_raw() itself."""
        route = self.router.route(arbitration_id)
        if len(route) != 1 or self._echo[route[0]] is not None:
            return self.send_raw
        i = route[0]
        name = self.names[i]
        sends = self._sends
        if sends is None:
            sends = self._sends = tuple(transmitter(b) for b in self.buses)
        send = sends[i]
        errors = self.tx_errors

        def tx(arb: int, data: bytes, is_fd: bool = False, bitrate_switch: bool = False) -> None:
            try:
                send(arb, data, is_fd, bitrate_switch)
            except Exception as e:
                errors[name] += 1
                raise can.CanOperationError(f"send failed on {name}: {type(e).__name__}: {one_line(e, 120)}") from None

        return tx

    def _on_route(self, arb: int, data, send_on) -> None:
        """`send_on(i)` for every bus i of the route of id `arb`, the echo of each bus that may return it noted."""
        route = self.router.route(arb)
        if not route:
            raise self._no_bus_error(arb)
        failed = None
        for i in route:
            try:
                send_on(i)
            except Exception as e:
                name = self.names[i]
                self.tx_errors[name] += 1
                failed = (failed + "; " if failed else "") + f"{name}: {type(e).__name__}: {one_line(e, 120)}"
                continue
            echo = self._echo[i]
            if echo is not None:
                echo.append((arb, bytes(data)))
        if failed:
            raise can.CanOperationError(f"send failed on {failed}")

    # ------------------------------------------------------------ receive
    def recv_nowait(self):
        """The next frame waiting on any bus, or None, without waiting (the CAN link's fast path): recv()'s
        round-robin, echo filter and channel names through each bus's fast reader (amrd.io.can.fastrx)."""
        takes = self._takes
        if takes is None:
            takes = self._takes = tuple(reader(b) for b in self.buses)
        return self._poll_once(takes)

    def _poll_once(self, takes=None):
        """One frame waiting on any bus (round-robin from the bus after the last one read), or None.
        `takes`: per bus, how to take its next frame (None: python-can's recv(timeout=0.0))."""
        n = len(self.buses)
        start = self._next
        for step in range(n):
            i = (start + step) % n
            take = takes[i] if takes is not None else functools.partial(self.buses[i].recv, 0.0)
            echo = self._echo[i]
            while True:
                m = take()
                if m is None:
                    break
                if echo is not None and not m.is_error_frame:
                    key = (m.arbitration_id, bytes(m.data))
                    try:
                        echo.remove(key)
                    except ValueError:
                        pass
                    else:
                        self.own_echo_frames += 1
                        continue
                m.channel = self.names[i]
                self._next = (i + 1) % n
                return m
        return None

    def _recv_internal(self, timeout: float | None):
        m = self._poll_once()
        if m is not None or timeout == 0.0:
            return m, False
        end = None if timeout is None else time.monotonic() + timeout
        fds = self._fds()
        while True:
            left = None if end is None else end - time.monotonic()
            if left is not None and left <= 0:
                return None, False
            if fds is not None:
                try:
                    select.select(fds, [], [], left)
                except (OSError, ValueError):
                    fds = None  # a descriptor went away: poll the buses instead
            else:
                time.sleep(POLL_S if left is None else min(POLL_S, left))
            m = self._poll_once()
            if m is not None:
                return m, False

    def _fds(self):
        """Every bus's file descriptor, or None when one has none (then recv polls)."""
        out = []
        for b in self.buses:
            try:
                fd = b.fileno()
            except (NotImplementedError, AttributeError, OSError, ValueError):
                return None
            if not isinstance(fd, int) or fd < 0:
                return None
            out.append(fd)
        return out

    def shutdown(self) -> None:
        for b in self.buses:
            try:
                b.shutdown()
            except Exception:
                pass
        super().shutdown()
