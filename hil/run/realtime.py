"""Real time: `daemon.run()` on the monotonic clock in its own thread (the daemon's own fixed-rate loop);
the nodes thread blocks on the bus and advances the plant at every SYNC by the elapsed monotonic time (and
records); a mocap thread publishes at its rate. The daemon's telemetry is received over zenoh, at the build's
zenoh.telemetry_hz as on the robot (hil.run.options.prepared_build), its bytes kept by the subscriber and decoded
when the recorder takes them (hil.run.recording.StateTap): everything in this process shares one interpreter
lock, and at every tick the daemon's document and its decoding took the nodes thread's time in a lift.
`cyclictest` (if on PATH; verbose, one line per wake-up) runs alongside for the same duration, so that the
daemon's wake-up lateness can be judged against the OS's own, and a canary thread samples its own
wake-up lateness: both are the witnesses of the host's stalls that `hil.results.attribution` holds every trip
out of RUNNING against."""
from __future__ import annotations

import threading
import time

from amrd import payloads
from amrd.bench.cyclictest import Cyclictest

from hil.results.attribution import Canary, canary_cpus, canary_period, witness_threshold
from hil.run.drive import Drive
from hil.run.recording import StateTap

READY_TIMEOUT_S = 10.0
JOIN_TIMEOUT_S = 5.0


class Realtime(Drive):
    def __init__(self, *a, **kw):
        super().__init__(*a, **kw)
        self.telemetry = StateTap(payloads.loads)  # the latest telemetry document, decoded when recorded
        self.servo_timing: dict = {}  # sync_interval_us, command_age_us (hil.world.servo_timing), feedback_age_us
        # (the daemon's CAN link's: amrd.io.can.rx)

    def run(self) -> None:
        rig = self.rig
        stop = threading.Event()
        errors: list = []
        sub = rig.session.declare_subscriber(payloads.keys(rig.build.zenoh.robot)["state"],
                                             self.telemetry.on_state)

        def guarded(fn):
            def main():
                try:
                    fn(stop)
                except Exception as e:  # reported by run()
                    errors.append(e)
            return main

        threads = [threading.Thread(target=guarded(self._nodes_main), name="hil-nodes", daemon=True),
                   threading.Thread(target=guarded(self._mocap_main), name="hil-mocap", daemon=True)]
        dthread = threading.Thread(target=rig.daemon.run, name="amrd-loop", daemon=True)
        for t in threads:
            t.start()
        dthread.start()
        try:
            self.canary = Canary(canary_period(rig.build), witness_threshold(rig.build), cpus=canary_cpus(rig.build))
            self.canary.start()
            self._start()
            ct = Cyclictest(self.duration, int(round(self.dt * 1e6)), verbose=True) if self.opts.cyclictest else None
            if ct:
                ct.start()
            self.cyclictest = ct
            wall0 = time.monotonic()
            end = wall0 + self.duration
            while time.monotonic() < end and not errors:
                time.sleep(0.1)
                self._poll()
                self.progress(self.tau)
                self.trips.poll()
                if self.soak is not None:
                    self.soak.sample(time.monotonic() - wall0, self.tau)
            self.progress(self.tau, final=True)
            self.trips.poll()
            self.t_end = time.monotonic()  # the witnesses' coverage ends here: later trips are the teardown's
            # the loop's figures end with the window: cyclictest's output parsed after it is not the daemon's
            rig.daemon.request_shutdown()
            dthread.join(timeout=JOIN_TIMEOUT_S)
            self.cyclictest_result = ct.stop() if ct else None
            self.servo_timing = {**rig.nodes.timing(), "feedback_age_us": rig.daemon.feedback_age.stats(1e6),
                                 "nodes": "thread"}
        finally:
            if self.canary is not None:
                self.canary.stop()
            rig.daemon.request_shutdown()
            dthread.join(timeout=JOIN_TIMEOUT_S)
            stop.set()
            for t in threads:
                t.join(timeout=JOIN_TIMEOUT_S)
            try:
                sub.undeclare()
            except Exception:
                pass
        if errors:
            raise errors[0]

    def _poll(self) -> None:
        """Called every 0.1 s of the run by the main thread (the operator's session watches the state)."""

    def _start(self) -> None:
        """Wait (bounded) for the daemon to be ready, preroll, trajectory + start; the motion begins."""
        rig = self.rig
        rig.wait_daemon_ready(READY_TIMEOUT_S)
        if self.opts.start_gate is not None:  # started together with other runs (hil.studies.fleet)
            self.opts.start_gate.wait()
        time.sleep(self.opts.preroll_s)
        self.replies["trajectory"] = rig.command("trajectory", self.trajectory)
        self.replies["start"] = self.start_command()
        self._check_started()
        t0 = rig.daemon.t_start
        self.t_start = t0 if t0 is not None else rig.clock.now()
        with rig.lock:
            self._begin_motion()
            self.telemetry.clear()
        rig.daemon.loop.lateness.clear()  # the lateness figures cover the motion only
        rig.daemon.pose_to_can.clear()
        rig.daemon.tick_ring.clear()  # so do the tick's duration and its split
        rig.daemon.split.clear()
        rig.nodes.clear_timing()
        rig.daemon.feedback_age.clear()

    def _nodes_main(self, stop: threading.Event) -> None:
        rig = self.rig
        while not stop.is_set():
            if rig.nodes.wait_sync(rig.clock.now, timeout=0.1):
                now = rig.clock.now()
                if self.t_start is not None:
                    self.tau = now - self.t_start
                    rig.faults.update(self.tau, now)
                    with rig.lock:
                        self.recorder.record(self.tau, self.telemetry.take())
                # drain what is left (commands of the next tick arrive after the next SYNC anyway)
                rig.nodes.pump(now, now_fn=rig.clock.now)

    def _mocap_main(self, stop: threading.Event) -> None:
        rig = self.rig
        period = 1.0 / rig.sc.mocap.rate_hz
        nxt = time.monotonic()
        while not stop.is_set():
            now = rig.clock.now()
            with rig.lock:  # the plant's lock for the sample alone: the nodes thread's Sync does not wait
                rig.mocap.sample_due(now)  # on the encoding and the send (nor on the interpreter lock they let go)
            rig.mocap.publish_due(now)
            nxt += period
            dt = nxt - time.monotonic()
            if dt > 0:
                time.sleep(dt)
            else:
                nxt = time.monotonic()
