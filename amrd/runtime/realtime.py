"""Real-time knobs (build section `realtime`), each applied only when permitted and reported when
not — never fatal:

  sched_fifo_priority  SCHED_FIFO at that priority for the calling (control) thread; 0 = not requested
  lock_memory          mlockall(MCL_CURRENT | MCL_FUTURE), with MCL_ONFAULT unless lock_memory_pages: all
  cpu_affinity         os.sched_setaffinity of the calling thread to those CPUs
  freeze_gc            gc.collect() then gc.freeze() after start-up (start-up objects never scanned again)
  switch_interval_s    sys.setswitchinterval: a thread that wants the interpreter lock asks its holder to
                       drop it after this long (Python's 5 ms is 2.5 periods at 500 Hz); process-wide

  helper_fifo_priority SCHED_FIFO (below the control thread's) and the CPUs other than its own for the daemon's
                       helper threads that take the interpreter lock (the telemetry publisher): `helper(tid,
                       section)`, applied by the daemon once the control thread is SCHED_FIFO. A SCHED_OTHER
                       thread the OS preempts while it holds the lock holds up the loop until it runs again
                       (milliseconds on a loaded host: the loop's late wake-ups and waits within a phase)

  helper_cpus          the CPUs of those helper threads (any SCHED_FIFO aside): "any" (as started: every CPU),
                       "loop" (cpu_affinity's: a helper then runs only while the control thread sleeps or
                       waits for the lock, so one that holds the lock is never preempted by other load on
                       another CPU) or "others": `helper_placement(tid, section, name)`; the zenoh input
                       callbacks' threads are placed the same way (`helpers`)

  selection_cpu        the selection worker process's CPUs  } `worker(pid, section)`, applied by the
  selection_nice       its nice, SCHED_OTHER                } selector when it starts the worker

  zenoh_fifo_priority  SCHED_FIFO at that priority for the threads a network library starts (the pose
                       path's receive threads and the callback thread they start): `threads_started_fifo`
                       around the session's open, applied by the zenoh link (amrd.io.zenoh.link)

  control_core         not a knob but what the robot computer gives cpu_affinity's CPUs (isolated, nohz_full, a
                       PREEMPT_RT kernel, shallow idle states, the performance governor, no IRQs that may move
                       elsewhere): `amrd.runtime.cpucore.report`, read, never changed; "applied" when nothing
                       lacks, else the detail names each lack and its fix (docs/service.md, The control core)

`apply(section)` returns one report per knob: {"knob", "requested", "applied": bool, "detail"} (control_core's
with its "facts" and "lacks" too).

Why the open is wrapped: on Linux a new thread inherits the scheduling policy and priority of the thread
that creates it, so the threads a library's runtime starts while the calling thread is SCHED_FIFO are
SCHED_FIFO too, and so are the threads those start later (zenoh's callback threads are started by its
receive threads on the first sample). Threads that already exist (a runtime another session of the same
process started earlier) are set by thread id through `set_fifo_by_name`.
"""
from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import errno
import gc
import os
import re
import sys
import threading

from amrd.runtime import cpucore

MCL_CURRENT = 1
MCL_FUTURE = 2
MCL_ONFAULT = 4  # Linux 4.4: lock pages as they are faulted in, not all at once


def _report(knob: str, requested, wanted: bool = True) -> dict:
    """A knob's report (`apply`'s record) before it is applied: "not requested" when not `wanted`."""
    return {"knob": knob, "requested": requested, "applied": False, "detail": "" if wanted else "not requested"}


def _sched_fifo(prio: int) -> dict:
    r = _report("sched_fifo_priority", prio, wanted=prio > 0)
    if r["detail"]:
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


def mlockall_flags(pages: str) -> int:
    """The mlockall flags of lock_memory_pages: "touched" adds MCL_ONFAULT (each page locked when first used),
    "all" faults in and locks every mapping now and at its creation."""
    if pages not in ("touched", "all"):
        raise ValueError(f"lock_memory_pages: {pages!r}, expected 'touched' or 'all'")
    return MCL_CURRENT | MCL_FUTURE | (MCL_ONFAULT if pages == "touched" else 0)


def _mlockall(enabled: bool, pages: str = "touched") -> dict:
    r = _report("lock_memory", enabled, wanted=bool(enabled))
    if r["detail"]:
        return r
    try:
        flags = mlockall_flags(pages)
    except ValueError as e:  # apply() never raises: a section that bypassed the schema is reported
        r["detail"] = str(e)
        return r
    names = "MCL_CURRENT|MCL_FUTURE" + ("|MCL_ONFAULT" if flags & MCL_ONFAULT else "")
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        if libc.mlockall(flags) != 0:
            err = ctypes.get_errno()
            r["detail"] = f"mlockall({names}) failed: {os.strerror(err)}" + (
                " (MCL_ONFAULT needs Linux 4.4: lock_memory_pages: all)" if err == errno.EINVAL and flags & MCL_ONFAULT
                else " (needs CAP_IPC_LOCK or LimitMEMLOCK=infinity)")
        else:
            r.update(applied=True, detail=f"mlockall({names})")
    except (OSError, AttributeError) as e:
        r["detail"] = f"mlockall unavailable: {e}"
    return r


def _affinity(cpus) -> dict:
    r = _report("cpu_affinity", cpus, wanted=bool(cpus))
    if r["detail"]:
        return r
    if not hasattr(os, "sched_setaffinity"):
        r["detail"] = "os.sched_setaffinity unavailable on this platform"
        return r
    # the CPUs asked for, not those of the inherited affinity: a process systemd starts on a kernel with isolcpus=
    # inherits the housekeeping CPUs only, and the isolated control core is for the control thread to take; the
    # kernel keeps what is online and in the process's cpuset, and refuses a set with none of those (EINVAL)
    try:
        os.sched_setaffinity(0, set(cpus))
        got = os.sched_getaffinity(0)
        r.update(applied=True, detail=f"CPUs {sorted(got)}" + ("" if got == set(cpus) else f" (of {sorted(cpus)})"))
    except (OSError, ValueError, OverflowError) as e:  # a CPU number no mask holds: a section past the schema
        r["detail"] = (f"none of CPUs {sorted(cpus)} is online and in the process's cpuset"
                       if getattr(e, "errno", None) == errno.EINVAL
                       else f"sched_setaffinity failed: {getattr(e, 'strerror', None) or e}")
    return r


def freeze_gc(enabled: bool) -> dict:
    r = _report("freeze_gc", enabled, wanted=bool(enabled))
    if r["detail"]:
        return r
    gc.collect()
    if hasattr(gc, "freeze"):
        gc.freeze()
        r.update(applied=True, detail=f"{gc.get_freeze_count()} objects frozen")
    else:
        r["detail"] = "gc.freeze unavailable"
    return r


def switch_interval(seconds) -> dict:
    r = _report("switch_interval_s", seconds)
    if seconds is None:
        r["detail"] = f"not requested (Python's {sys.getswitchinterval() * 1e3:g} ms)"
        return r
    sys.setswitchinterval(float(seconds))
    r.update(applied=True, detail=f"{sys.getswitchinterval() * 1e6:g} us")
    return r


def apply(section: dict, gc_too: bool = True) -> list[dict]:
    """Apply the knobs to the calling thread/process; returns the reports (never raises)."""
    out = [_sched_fifo(int(section.get("sched_fifo_priority") or 0)),
           _mlockall(bool(section.get("lock_memory")), section.get("lock_memory_pages") or "touched"),
           _affinity(section.get("cpu_affinity")),
           switch_interval(section.get("switch_interval_s"))]
    if gc_too:
        out.append(freeze_gc(bool(section.get("freeze_gc"))))
    out.append(cpucore.report(section))  # what the loop's CPUs are given: read after the knobs, never changed
    return out


def helper(tid: int, section: dict, name: str) -> dict:
    """SCHED_FIFO helper_fifo_priority (below sched_fifo_priority) for the thread `tid`, on the CPUs other than
    cpu_affinity's when there are any; only while the calling (control) thread is SCHED_FIFO. Never raises."""
    want = int(section.get("helper_fifo_priority") or 0)
    r = _report("helper_fifo_priority", want, wanted=want > 0)
    r["thread"] = name
    if want <= 0:
        return r
    try:
        loop_fifo = os.sched_getscheduler(0) == os.SCHED_FIFO
        loop_prio = os.sched_getparam(0).sched_priority
    except (AttributeError, OSError) as e:
        r["detail"] = f"the control thread's policy unknown: {e}"
        return r
    if not loop_fifo:  # nothing to stay below: not asked for (no 'not applied' event)
        r.update(requested=0, detail="not requested: the control thread is not SCHED_FIFO")
        return r
    p = _fifo_priority(min(want, loop_prio - 1))
    if p >= loop_prio:
        r["detail"] = f"no SCHED_FIFO priority below the control thread's {loop_prio}"
        return r
    try:
        os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(p))
    except PermissionError:
        r["detail"] = "not permitted"
        return r
    except OSError as e:
        r["detail"] = f"sched_setscheduler failed: {e.strerror or e}"
        return r
    detail = f"{name}: SCHED_FIFO priority {p}"
    mine = set(section.get("cpu_affinity") or [])
    try:
        rest = sorted(set(os.sched_getaffinity(tid)) - mine) if mine else []
        if rest:
            os.sched_setaffinity(tid, rest)
            detail += f" on CPUs {rest}"
    except OSError as e:
        detail += f" (CPUs not set: {e.strerror or e})"
    r.update(applied=True, detail=detail)
    return r


def helpers(section: dict, threads, callbacks=()) -> list[dict]:
    """The daemon's helper threads [(name, tid)]: `helper` and `helper_placement` for each; the network
    library's input callback threads `callbacks` (they take the lock per sample, at the library's own
    priority, zenoh_fifo_priority): `helper_placement` only. One report per knob and thread."""
    out = [f(tid, section, name) for name, tid in threads if tid is not None for f in (helper, helper_placement)]
    return out + [helper_placement(tid, section, name) for name, tid in callbacks if tid is not None]


def helper_placement(tid: int, section: dict, name: str) -> dict:
    """The CPUs of the helper thread `tid` by helper_cpus: "loop" cpu_affinity's, "others" every CPU of the
    process but cpu_affinity's, "any" untouched; nothing without cpu_affinity. Never raises."""
    want = str(section.get("helper_cpus") or "any")
    mine = sorted(set(section.get("cpu_affinity") or []))
    r = _report("helper_cpus", 0 if want == "any" else want, wanted=want != "any")
    r["thread"] = name
    if r["detail"]:
        return r
    if not mine:
        r["detail"] = f"{name}: helper_cpus {want!r} needs realtime.cpu_affinity (the control thread's CPUs)"
        return r
    try:
        cpus = mine if want == "loop" else sorted(set(os.sched_getaffinity(tid)) - set(mine))
        if not cpus:
            r["detail"] = f"{name}: no CPU other than {mine}"
            return r
        os.sched_setaffinity(tid, cpus)
    except (AttributeError, OSError) as e:
        r["detail"] = f"{name}: sched_setaffinity failed: {getattr(e, 'strerror', None) or e}"
        return r
    r.update(applied=True, detail=f"{name} on CPUs {cpus}")
    return r


def worker(pid: int, section: dict) -> list[dict]:
    """The selection worker process `pid`: SCHED_OTHER (it must never inherit the control thread's
    SCHED_FIFO), nice `selection_nice`, CPUs `selection_cpu`. Reports like `apply` (never raises)."""
    out = []
    r = _report("selection_sched_other", True)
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
    r = _report("selection_nice", nice)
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
    r = _report("selection_cpu", cpus)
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


POLICY_NAMES = {0: "SCHED_OTHER", 1: "SCHED_FIFO", 2: "SCHED_RR", 3: "SCHED_BATCH", 5: "SCHED_IDLE"}


def thread_table(tids=None) -> list[dict]:
    """This process's threads (or those of `tids` still alive): {"tid", "comm", "python" (the Python thread's
    name or None), "policy", "priority"}. Threads that end while being read are left out."""
    py = {t.native_id: t.name for t in threading.enumerate() if t.native_id is not None}
    try:
        ids = sorted(int(t) for t in os.listdir("/proc/self/task")) if tids is None else sorted(tids)
    except OSError:
        return []
    out = []
    for tid in ids:
        try:
            with open(f"/proc/self/task/{tid}/comm") as f:
                comm = f.read().strip()
            pol = os.sched_getscheduler(tid)
            prio = os.sched_getparam(tid).sched_priority
        except (OSError, AttributeError):
            continue
        out.append({"tid": tid, "comm": comm, "python": py.get(tid), "policy": POLICY_NAMES.get(pol, str(pol)),
                    "priority": prio})
    return out


def _tids() -> set[int]:
    try:
        return {int(t) for t in os.listdir("/proc/self/task")}
    except OSError:
        return set()


def _fifo_priority(prio: int) -> int:
    return min(max(int(prio), os.sched_get_priority_min(os.SCHED_FIFO)), os.sched_get_priority_max(os.SCHED_FIFO))


@contextlib.contextmanager
def threads_started_fifo(prio: int, knob: str = "zenoh_fifo_priority"):
    """Run the body with the calling thread at SCHED_FIFO `prio` (0: untouched), so the threads started in
    it inherit that policy; the calling thread's own policy is restored afterwards. Yields the report
    {"knob", "requested", "applied", "detail", "threads": the threads started in the body, as
    `thread_table`}; never raises for the scheduling (the body runs either way)."""
    r = {"knob": knob, "requested": int(prio), "applied": False, "detail": "not requested", "threads": []}
    if prio <= 0:
        yield r
        return
    if not hasattr(os, "sched_setscheduler"):
        r["detail"] = "os.sched_setscheduler unavailable on this platform"
        yield r
        return
    before = _tids()
    old_policy, old_param = os.sched_getscheduler(0), os.sched_getparam(0)
    raised = False
    try:
        p = _fifo_priority(prio)
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(p))
        raised = True
        r.update(applied=True, detail=f"threads started at SCHED_FIFO priority {p}")
    except PermissionError:
        r["detail"] = "not permitted (needs CAP_SYS_NICE or LimitRTPRIO / an RLIMIT_RTPRIO >= the priority)"
    except OSError as e:
        r["detail"] = f"sched_setscheduler failed: {e.strerror or e}"
    try:
        yield r
    finally:
        if raised:
            try:
                os.sched_setscheduler(0, old_policy, old_param)
            except OSError as e:  # lowering one's own priority is always permitted; reported if not
                r["detail"] += f"; restoring the calling thread's policy failed: {e.strerror or e}"
        r["threads"] = thread_table(_tids() - before)


def set_fifo_by_name(pattern: "re.Pattern[str] | str", prio: int) -> list[dict]:
    """SCHED_FIFO `prio` for this process's threads whose name (comm) matches `pattern` and are not at it
    yet; returns what was done, one {"tid", "comm", "applied", "detail"} per such thread (never raises)."""
    pat = re.compile(pattern) if isinstance(pattern, str) else pattern
    out = []
    if prio <= 0 or not hasattr(os, "sched_setscheduler"):
        return out
    p = _fifo_priority(prio)
    for t in thread_table():
        if not pat.match(t["comm"]) or (t["policy"] == "SCHED_FIFO" and t["priority"] == p):
            continue
        d = {"tid": t["tid"], "comm": t["comm"], "applied": False, "detail": ""}
        try:
            os.sched_setscheduler(t["tid"], os.SCHED_FIFO, os.sched_param(p))
            d.update(applied=True, detail=f"SCHED_FIFO priority {p} (was {t['policy']} {t['priority']})")
        except PermissionError:
            d["detail"] = "not permitted"
        except OSError as e:
            d["detail"] = f"sched_setscheduler failed: {e.strerror or e}"
        out.append(d)
    return out


def describe_threads(report: dict) -> str:
    """The threads a `threads_started_fifo` report lists, one phrase: '7 at SCHED_FIFO 75' (or why not)."""
    if not report["requested"]:
        return "not requested"
    if not report["applied"]:
        return f"NOT at SCHED_FIFO {report['requested']}: {report['detail']}"
    by: dict[str, int] = {}
    for t in report["threads"]:
        k = f"{t['policy']} {t['priority']}" if t["policy"] == "SCHED_FIFO" else t["policy"]
        by[k] = by.get(k, 0) + 1
    return ", ".join(f"{n} at {k}" for k, n in sorted(by.items())) or "none started"
