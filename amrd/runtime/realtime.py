"""Real-time knobs (build section `realtime`), each applied only when permitted and reported when
not — never fatal:

  sched_fifo_priority  SCHED_FIFO at that priority for the calling (control) thread; 0 = not requested
  lock_memory          mlockall(MCL_CURRENT | MCL_FUTURE)
  cpu_affinity         os.sched_setaffinity of the calling thread to those CPUs
  freeze_gc            gc.collect() then gc.freeze() after start-up (start-up objects never scanned again)

  selection_cpu        the selection worker process's CPUs  } `worker(pid, section)`, applied by the
  selection_nice       its nice, SCHED_OTHER                } selector when it starts the worker

`apply(section)` returns one report per knob: {"knob", "requested", "applied": bool, "detail"}.
"""
from __future__ import annotations

import ctypes
import ctypes.util
import gc
import os

MCL_CURRENT = 1
MCL_FUTURE = 2


def _sched_fifo(prio: int) -> dict:
    r = {"knob": "sched_fifo_priority", "requested": prio, "applied": False, "detail": ""}
    if prio <= 0:
        r["detail"] = "not requested"
        return r
    if not hasattr(os, "sched_setscheduler"):
        r["detail"] = "os.sched_setscheduler unavailable on this platform"
        return r
    try:
        lo, hi = os.sched_get_priority_min(os.SCHED_FIFO), os.sched_get_priority_max(os.SCHED_FIFO)
        p = min(max(prio, lo), hi)
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(p))
        r.update(applied=True, detail=f"SCHED_FIFO priority {p}")
    except PermissionError:
        r["detail"] = "not permitted (needs CAP_SYS_NICE or LimitRTPRIO / an RLIMIT_RTPRIO >= the priority)"
    except OSError as e:
        r["detail"] = f"sched_setscheduler failed: {e.strerror or e}"
    return r


def _mlockall(enabled: bool) -> dict:
    r = {"knob": "lock_memory", "requested": enabled, "applied": False, "detail": ""}
    if not enabled:
        r["detail"] = "not requested"
        return r
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        if libc.mlockall(MCL_CURRENT | MCL_FUTURE) != 0:
            err = ctypes.get_errno()
            r["detail"] = f"mlockall failed: {os.strerror(err)} (needs CAP_IPC_LOCK or LimitMEMLOCK=infinity)"
        else:
            r.update(applied=True, detail="mlockall(MCL_CURRENT|MCL_FUTURE)")
    except (OSError, AttributeError) as e:
        r["detail"] = f"mlockall unavailable: {e}"
    return r


def _affinity(cpus) -> dict:
    r = {"knob": "cpu_affinity", "requested": cpus, "applied": False, "detail": ""}
    if not cpus:
        r["detail"] = "not requested"
        return r
    if not hasattr(os, "sched_setaffinity"):
        r["detail"] = "os.sched_setaffinity unavailable on this platform"
        return r
    try:
        avail = os.sched_getaffinity(0)
        want = set(cpus) & avail
        if not want:
            r["detail"] = f"none of CPUs {sorted(cpus)} is available (allowed: {sorted(avail)})"
            return r
        os.sched_setaffinity(0, want)
        r.update(applied=True, detail=f"CPUs {sorted(want)}" + ("" if want == set(cpus) else f" (of {sorted(cpus)})"))
    except OSError as e:
        r["detail"] = f"sched_setaffinity failed: {e.strerror or e}"
    return r


def freeze_gc(enabled: bool) -> dict:
    r = {"knob": "freeze_gc", "requested": enabled, "applied": False, "detail": ""}
    if not enabled:
        r["detail"] = "not requested"
        return r
    gc.collect()
    if hasattr(gc, "freeze"):
        gc.freeze()
        r.update(applied=True, detail=f"{gc.get_freeze_count()} objects frozen")
    else:
        r["detail"] = "gc.freeze unavailable"
    return r


def apply(section: dict, gc_too: bool = True) -> list[dict]:
    """Apply the knobs to the calling thread/process; returns the reports (never raises)."""
    out = [_sched_fifo(int(section.get("sched_fifo_priority") or 0)),
           _mlockall(bool(section.get("lock_memory"))),
           _affinity(section.get("cpu_affinity"))]
    if gc_too:
        out.append(freeze_gc(bool(section.get("freeze_gc"))))
    return out


def worker(pid: int, section: dict) -> list[dict]:
    """The selection worker process `pid`: SCHED_OTHER (it must never inherit the control thread's
    SCHED_FIFO), nice `selection_nice`, CPUs `selection_cpu`. Reports like `apply` (never raises)."""
    out = []
    r = {"knob": "selection_sched_other", "requested": True, "applied": False, "detail": ""}
    try:
        if hasattr(os, "sched_setscheduler"):
            os.sched_setscheduler(pid, os.SCHED_OTHER, os.sched_param(0))
            r.update(applied=True, detail="SCHED_OTHER")
        else:
            r["detail"] = "os.sched_setscheduler unavailable"
    except OSError as e:
        r["detail"] = f"sched_setscheduler failed: {e.strerror or e}"
    out.append(r)
    nice = section.get("selection_nice")
    r = {"knob": "selection_nice", "requested": nice, "applied": False, "detail": ""}
    if nice is None:
        r["detail"] = "not requested"
    else:
        try:
            os.setpriority(os.PRIO_PROCESS, pid, int(nice))
            r.update(applied=True, detail=f"nice {os.getpriority(os.PRIO_PROCESS, pid)}")
        except PermissionError:
            r["detail"] = "not permitted (a negative nice needs CAP_SYS_NICE)"
        except OSError as e:
            r["detail"] = f"setpriority failed: {e.strerror or e}"
    out.append(r)
    cpus = section.get("selection_cpu")
    r = {"knob": "selection_cpu", "requested": cpus, "applied": False, "detail": ""}
    if not cpus:
        r["detail"] = "not requested"
    elif not hasattr(os, "sched_setaffinity"):
        r["detail"] = "os.sched_setaffinity unavailable on this platform"
    else:
        try:
            want = set(cpus) & os.sched_getaffinity(0)
            if not want:
                r["detail"] = f"none of CPUs {sorted(cpus)} is available"
            else:
                os.sched_setaffinity(pid, want)
                r.update(applied=True, detail=f"CPUs {sorted(want)}")
        except OSError as e:
            r["detail"] = f"sched_setaffinity failed: {e.strerror or e}"
    out.append(r)
    return out
