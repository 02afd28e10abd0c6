"""cyclictest (Debian package rt-tests): the OS's own wake-up latency, measured beside the control loop's.

Always a bounded subprocess (-D seconds, stopped by its pid), and its two output formats parsed here:

  histogram  `-h MAX --histfile=F`: 'usec count' lines and '# Histogram Overflows' / '# Max Latencies'
             -> p50/p99/max (`Cyclictest`, one summary per HIL real-time run)
  verbose    `-v`: one 'thread: cycle: latency_us' line per wake-up -> the latencies themselves
             (`start_verbose`, `parse_verbose`: the loop bench cuts them to the loop's own window;
             `Cyclictest(verbose=True)`: the HIL's wake-up times, `wake_times`, to find the host's stalls). The lines
             go to a temporary file, never a pipe: a pipe nobody reads fills after ~64 kB (about 5 s at
             500 Hz) and then blocks cyclictest itself, which would measure its own blocking.
"""
from __future__ import annotations

import math
import os
import shutil
import signal
import subprocess
import tempfile
import time

import numpy as np

NOT_FOUND = "cyclictest not on PATH (Debian package rt-tests)"


def parse_histogram(text: str, max_us: int) -> dict:
    """The histogram file -> {p50, p99, max, samples, overflows} [us]. A percentile that falls among the
    overflows (latency >= max_us) reads as max_us. Raises ValueError when there is no sample."""
    buckets, counts, overflow, mx = [], [], 0, None
    for line in text.splitlines():
        if line.startswith("#"):
            if "Histogram Overflows" in line:
                overflow = int(line.split(":")[1].split()[0])
            elif "Max Latencies" in line:
                mx = int(line.split(":")[1].split()[0])
            continue
        parts = line.split()
        if len(parts) >= 2 and parts[0].isdigit():
            c = int(parts[1])
            if c:
                buckets.append(int(parts[0]))
                counts.append(c)
    total = sum(counts) + overflow
    if total == 0:
        raise ValueError("cyclictest produced no samples")
    cum = np.cumsum(counts)

    def pct(q):
        i = int(np.searchsorted(cum, q / 100.0 * total))
        return float(buckets[i]) if i < len(buckets) else float(max_us)

    return {"p50": pct(50), "p99": pct(99), "max": float(mx if mx is not None else (buckets[-1] if buckets else 0)),
            "samples": int(total), "overflows": int(overflow)}


def parse_verbose(text: str, period_us: int, skip_s: float = 0.0, with_index: bool = False):
    """`-v` lines 'thread: cycle: latency_us' -> latencies [us] (np.ndarray) of the cycles after the first
    `skip_s` seconds (cycle index * period); with_index: (cycle indices, latencies)."""
    skip = int(round(skip_s * 1e6 / period_us))
    lat, idx = [], []
    for line in text.splitlines():
        parts = line.replace(":", " ").split()
        if len(parts) == 3 and all(p.isdigit() for p in parts) and int(parts[1]) >= skip:
            lat.append(int(parts[2]))
            idx.append(int(parts[1]))
    if with_index:
        return np.asarray(idx, dtype=float), np.asarray(lat, dtype=float)
    return np.asarray(lat, dtype=float)


def start_verbose(seconds: float, period_us: int, prio: int = 0, cpu: int | None = None,
                  all_cpus: bool = False) -> subprocess.Popen:
    """cyclictest -v bounded by -D (SCHED_FIFO `prio` when > 0, pinned to `cpu` when given), one line per
    wake-up into a temporary file (`proc.out_file`); collect it with `communicate`. all_cpus: one thread
    pinned on every CPU, all at the same period (-S -d0), instead of one thread."""
    out = tempfile.TemporaryFile(mode="w+", prefix="amr-cyclictest-v-")
    threads = ["-S", "-d0"] if all_cpus else ["-t1"]
    try:
        proc = subprocess.Popen(["cyclictest", "-q", "-v", f"-D{int(max(1, seconds))}", f"-i{period_us}", "-m"] + threads
                                + ([f"-p{prio}"] if prio else []) + ([f"-a{cpu}"] if cpu is not None and not all_cpus else []),
                                stdout=out, stderr=subprocess.DEVNULL, text=True)
    except BaseException:
        out.close()
        raise
    proc.out_file = out
    return proc


def communicate(proc: subprocess.Popen, timeout: float) -> str:
    """Its output once it has ended; past `timeout`, SIGINT (it then prints what it has) to this pid only."""
    try:
        proc.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=5.0)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    f = getattr(proc, "out_file", None)
    if f is None:
        out, _ = proc.communicate()
        return out or ""
    try:
        f.seek(0)
        return f.read()
    finally:
        f.close()


def parse_verbose_threads(text: str) -> dict:
    """`-v` lines -> {thread: latencies [us] in cycle order} (several threads: -t N / -S)."""
    out: dict = {}
    for line in text.splitlines():
        parts = line.replace(":", " ").split()
        if len(parts) == 3 and all(p.isdigit() for p in parts):
            out.setdefault(int(parts[0]), []).append(int(parts[2]))
    return {k: np.asarray(v, dtype=float) for k, v in out.items()}


def wake_times(lat_us, t0: float, period_us: int) -> np.ndarray:
    """One thread's latencies [us], in cycle order, of a run started at `t0` -> the wake-up times on t0's
    clock. cyclictest's timer: the first deadline is t0 + period, each next one a period later, and after a
    wake-up later than the next deadline it skips every deadline already past — so after a stall the cycle
    index no longer counts periods (t0 + index x period drifts by every stall). Its own start-up, a few ms,
    is not known."""
    p = period_us * 1e-6
    lat = np.asarray(lat_us, dtype=float) * 1e-6
    out = np.empty(lat.shape[0])
    d = t0 + p
    for i in range(lat.shape[0]):
        w = d + lat[i]
        out[i] = w
        d += p
        if d <= w:
            d += p * (math.floor((w - d) / p) + 1)
    return out


class Cyclictest:
    """A histogram run for `duration_s` at `interval_us` (the control period). `start()`, then `stop()` ->
    the parse_histogram figures with interval_us, or None with the reason in `error`.

    verbose=True: one thread on every CPU (the host steals each vCPU on its own), one line per wake-up
    (`start_verbose`); `stop()` gives the same figures from the latencies of all threads (overflows 0) and
    keeps `wakes` = (wake deadlines on time.monotonic, latencies [s]), from which the HIL finds the host's
    stalls."""

    def __init__(self, duration_s: float, interval_us: int, max_us: int = 200_000, verbose: bool = False):
        self.exe = shutil.which("cyclictest")
        self.proc = None
        self.hist = None
        self.duration = max(1, int(math.ceil(duration_s)))
        self.interval = int(interval_us)
        self.max_us = int(max_us)
        self.verbose = bool(verbose)
        self.wakes = None
        self.t0 = None
        self.error = None if self.exe else NOT_FOUND

    def start(self) -> None:
        if not self.exe:
            return
        if self.verbose:
            self.t0 = time.monotonic()
            try:
                self.proc = start_verbose(self.duration, self.interval, all_cpus=True)
            except OSError as e:
                self.error = f"cyclictest did not start: {e}"
                self.proc = None
            return
        fd, self.hist = tempfile.mkstemp(prefix="amr-cyclictest-", suffix=".txt")
        os.close(fd)
        cmd = [self.exe, "-q", f"-D{self.duration}", f"-i{self.interval}", f"-h{self.max_us}", "-m",
               f"--histfile={self.hist}"]
        try:
            self.proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        except OSError as e:
            self.error = f"cyclictest did not start: {e}"
            self.proc = None

    def stop(self, timeout: float = 10.0) -> dict | None:
        if self.proc is None:
            return None
        if self.verbose:
            per = parse_verbose_threads(communicate(self.proc, self.duration + timeout))
            if not per or not sum(v.size for v in per.values()):
                self.error = "cyclictest produced no samples"
                return None
            lat = np.concatenate(list(per.values()))
            self.wakes = (np.concatenate([wake_times(v, self.t0, self.interval) for v in per.values()]), lat * 1e-6)
            p50, p99 = np.percentile(lat, (50, 99))
            return {"p50": float(p50), "p99": float(p99), "max": float(lat.max()), "samples": int(lat.size),
                    "overflows": 0, "interval_us": self.interval}
        communicate(self.proc, self.duration + timeout)
        try:
            with open(self.hist) as f:
                res = parse_histogram(f.read(), self.max_us)
        except OSError as e:
            self.error = f"cyclictest histogram not readable: {e}"
            return None
        except ValueError as e:
            self.error = str(e)
            return None
        finally:
            try:
                os.unlink(self.hist)
            except OSError:
                pass
        return {**res, "interval_us": self.interval}
