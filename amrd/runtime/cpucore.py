"""What the robot computer gives the loop's CPU (`realtime.cpu_affinity`): whether that core is the loop's own
or shared with the rest of the system, read from the kernel's files and reported, never changed.

A loop that shares its core finds its caches evicted between two ticks (docs/performance.md, "The host's
caches in every robot set") and is woken late by other work; the remedy is the platform's: an isolated
control core (docs/service.md, "The control core"). The facts, per loop CPU:

  isolated     in /sys/devices/system/cpu/isolated (isolcpus=, or an isolated cgroup cpuset partition)
  nohz_full    in /sys/devices/system/cpu/nohz_full (no scheduler tick while one task runs; the file is
               absent on a kernel built without NO_HZ_FULL)
  preempt      the kernel's preemption model: PREEMPT_RT (/sys/kernel/realtime, or the uname version),
               PREEMPT_DYNAMIC, PREEMPT or none/voluntary
  idle         the cpuidle driver and the CPU's idle states, and the deepest enabled state's exit latency
  governor     the cpufreq governor (absent on most VMs)
  irqs         the IRQs whose affinity lets them run there (/proc/irq/N), and how many of those may run
               elsewhere too (irqaffinity= moves them off)

    facts = read_facts([3])           # root="/" : a test passes a fake tree
    lacks(facts, [3])                 # ["not isolated (kernel command line isolcpus=, ...)", ...]
    describe(facts, [3])              # "CPU 3: isolated, nohz_full, PREEMPT_RT, idle ..., 2 IRQs"
    report(section)                   # realtime.apply's record, knob "control_core"

A fact that cannot be read is None (unknown): never a lack, and `describe` says unknown. Only a wrong argument
raises.
"""
from __future__ import annotations

import os
import re

KNOB = "control_core"
IDLE_LATENCY_MAX_US = 20  # an idle state slower to leave than this is a lack (a 500 Hz period is 2000 us)
MAX_IDLE_STATES = 16  # cpuidle states per CPU read at most (drivers have fewer than 10)
MAX_IRQS = 8192  # /proc/irq entries read at most (a few thousand on the largest machines)
DOC = "docs/service.md, The control core"

_RANGE = re.compile(r"^(\d+)(?:-(\d+))?$")


def parse_cpulist(text: str) -> frozenset[int]:
    """The kernel's cpulist format ("0-2,5", "3"; "" or a bare newline: none) as a set of CPUs."""
    if not isinstance(text, str):
        raise TypeError(f"cpulist: expected a str, got {type(text).__name__}")
    out: set[int] = set()
    body = text.strip()
    if not body:
        return frozenset()
    for part in body.split(","):
        m = _RANGE.match(part.strip())
        if not m or (m.group(2) is not None and int(m.group(2)) < int(m.group(1))):
            raise ValueError(f"cpulist {text!r}: {part!r} is not a CPU or a range lo-hi")
        lo = int(m.group(1))
        out.update(range(lo, int(m.group(2) or lo) + 1))
    return frozenset(out)


def _read(root: str, rel: str) -> str | None:
    """The text of `root`/`rel`, or None when it is absent or unreadable."""
    try:
        with open(os.path.join(root, rel)) as f:
            return f.read()
    except (OSError, UnicodeDecodeError):
        return None


def _cpulist_file(root: str, rel: str) -> list[int] | None:
    text = _read(root, rel)
    if text is None:
        return None
    try:
        return sorted(parse_cpulist(text))
    except ValueError:
        return None


def isolated_cpus(root: str = "/") -> list[int]:
    """The CPUs the kernel isolates (/sys/devices/system/cpu/isolated); [] when none or unknown."""
    return _cpulist_file(root, "sys/devices/system/cpu/isolated") or []


def preempt_model(root: str = "/", uname_version: str | None = None) -> str:
    """PREEMPT_RT, PREEMPT_DYNAMIC, PREEMPT or none/voluntary: /sys/kernel/realtime, else the uname version."""
    if (_read(root, "sys/kernel/realtime") or "").strip() == "1":
        return "PREEMPT_RT"
    v = os.uname().version if uname_version is None else uname_version
    for model in ("PREEMPT_RT", "PREEMPT_DYNAMIC", "PREEMPT"):
        if model in v:
            return model
    return "none/voluntary"


def idle_states(root: str, cpu: int) -> list[dict] | None:
    """The CPU's cpuidle states [{"name", "latency_us", "disabled"}] (None without a cpuidle directory)."""
    base = f"sys/devices/system/cpu/cpu{cpu}/cpuidle"
    if not os.path.isdir(os.path.join(root, base)):
        return None
    out = []
    for k in range(MAX_IDLE_STATES):
        lat = _read(root, f"{base}/state{k}/latency")
        if lat is None:
            if not os.path.isdir(os.path.join(root, f"{base}/state{k}")):
                break
            continue  # a state whose latency cannot be read: left out
        try:
            latency = int(lat.strip())
        except ValueError:
            continue
        name = (_read(root, f"{base}/state{k}/name") or f"state{k}").strip()
        disabled = (_read(root, f"{base}/state{k}/disable") or "0").strip() not in ("", "0")
        out.append({"name": name, "latency_us": latency, "disabled": disabled})
    return out


def deepest_us(states: list[dict] | None, dma_latency_us: int | None = None) -> int | None:
    """The largest exit latency among the enabled states (and, with a PM QoS request held, among those it
    allows: exit latency at most `dma_latency_us`); 0 without any; None when the states are unknown."""
    if states is None:
        return None
    lats = [s["latency_us"] for s in states if not s["disabled"]
            and (dma_latency_us is None or s["latency_us"] <= dma_latency_us)]
    return max(lats, default=0)


def irq_counts(root: str, cpus) -> dict | None:
    """{"per_cpu": {cpu: IRQs that may run there}, "total": distinct IRQs that may run on one of `cpus`,
    "movable": those of them whose allowed CPUs reach beyond `cpus`} from /proc/irq/N (effective_affinity_list
    where the kernel has it, else smp_affinity_list; unreadable ones skipped); None without /proc/irq."""
    try:
        names = sorted((n for n in os.listdir(os.path.join(root, "proc/irq")) if n.isdigit()), key=int)[:MAX_IRQS]
    except OSError:
        return None
    mine = frozenset(cpus)
    per = {c: 0 for c in sorted(mine)}
    total = movable = 0
    for n in names:
        allowed = _cpulist_file(root, f"proc/irq/{n}/smp_affinity_list")
        there = _cpulist_file(root, f"proc/irq/{n}/effective_affinity_list")
        there = allowed if there is None else there
        if there is None:
            continue
        hit = mine.intersection(there)
        for c in hit:
            per[c] += 1
        if hit:
            total += 1
            movable += bool(allowed is not None and set(allowed) - mine)
    return {"per_cpu": per, "total": total, "movable": movable}


def _check_cpus(cpus) -> list[int]:
    if isinstance(cpus, (str, bytes)) or not hasattr(cpus, "__iter__"):
        raise TypeError(f"cpus: expected a list of CPU numbers, got {cpus!r}")
    out = sorted(set(cpus))
    if not out or any(not isinstance(c, int) or isinstance(c, bool) or c < 0 for c in out):
        raise ValueError(f"cpus: {cpus!r}, expected one or more CPU numbers >= 0 (realtime.cpu_affinity)")
    return out


def read_facts(cpus, root: str = "/", uname_version: str | None = None) -> dict:
    """The facts of the loop's CPUs `cpus` (see the module's docstring); an unreadable one is None."""
    cpus = _check_cpus(cpus)
    sysdir = "sys/devices/system/cpu"
    driver = _read(root, f"{sysdir}/cpuidle/current_driver")
    irqs = irq_counts(root, cpus)
    per = []
    for c in cpus:
        states = idle_states(root, c)
        gov = _read(root, f"{sysdir}/cpu{c}/cpufreq/scaling_governor")
        per.append({"cpu": c, "idle_states": states, "idle_deepest_us": deepest_us(states),
                    "governor": gov.strip() if gov is not None else None,
                    "irqs": irqs["per_cpu"][c] if irqs else None})
    return {"cpus": cpus, "isolated": _cpulist_file(root, f"{sysdir}/isolated"),
            "nohz_full": _cpulist_file(root, f"{sysdir}/nohz_full"),
            "preempt": preempt_model(root, uname_version),
            "idle_driver": driver.strip() if driver is not None else None, "per_cpu": per,
            "irqs": irqs["total"] if irqs else None, "irqs_movable": irqs["movable"] if irqs else None}


def _which(subset, cpus) -> str:
    """'' when every loop CPU is in `subset`, else 'CPU 2 ' / 'CPUs 2,3 ': the ones a phrase is about."""
    if len(subset) == len(cpus):
        return ""
    return ("CPU " if len(subset) == 1 else "CPUs ") + ",".join(map(str, subset)) + " "


def shortfalls(facts: dict, cpus, dma_latency_us: int | None = None) -> list[tuple[str, str]]:
    """What the loop's core lacks, as (what, the fix) pairs; unknown facts are not counted."""
    cpus = _check_cpus(cpus)
    per = {p["cpu"]: p for p in facts.get("per_cpu") or []}
    out = []
    for key, fix in (("isolated", "kernel command line isolcpus=, or a cgroup cpuset partition"),
                     ("nohz_full", "nohz_full=")):
        if facts.get(key) is not None:
            missing = [c for c in cpus if c not in facts[key]]
            if missing:
                out.append((f"{_which(missing, cpus)}not {key}", fix))
    model = facts.get("preempt")
    if model and model != "PREEMPT_RT":
        out.append((f"kernel {model}, not PREEMPT_RT", "a -rt kernel, e.g. Debian's linux-image-rt-amd64"))
    deep = [d for d in (deepest_us(per.get(c, {}).get("idle_states"), dma_latency_us) for c in cpus) if d is not None]
    if deep and max(deep) > IDLE_LATENCY_MAX_US:
        out.append((f"idle states up to {max(deep)} µs exit latency", "realtime.cpu_dma_latency_us, or disable them"))
    govs = sorted({g for c in cpus if (g := per.get(c, {}).get("governor")) is not None and g != "performance"})
    if govs:
        out.append((f"cpufreq governor {'/'.join(govs)}", "performance"))
    if facts.get("irqs_movable"):
        n = facts["irqs_movable"]
        out.append((f"{n} IRQ{'s' if n != 1 else ''} may run there", "irqaffinity=, or /proc/irq/N/smp_affinity_list"))
    return out


def lacks(facts: dict, cpus, dma_latency_us: int | None = None) -> list[str]:
    """What the loop's core lacks, each a short phrase naming its fix: 'not nohz_full (nohz_full=)'."""
    return [f"{what} ({fix})" for what, fix in shortfalls(facts, cpus, dma_latency_us)]


def cpus_text(cpus) -> str:
    cpus = _check_cpus(cpus)
    return ("CPU " if len(cpus) == 1 else "CPUs ") + ",".join(map(str, cpus))


def describe(facts: dict, cpus) -> str:
    """One line: 'CPU 3: isolated, nohz_full, PREEMPT_RT, idle haltpoll (deepest 1 µs), governor performance,
    2 IRQs' (a fact not known is 'unknown')."""
    cpus = _check_cpus(cpus)
    per = {p["cpu"]: p for p in facts.get("per_cpu") or []}
    parts = []
    for key, absent in (("isolated", "isolated unknown"), ("nohz_full", "nohz_full unknown (no NO_HZ_FULL)")):
        if facts.get(key) is None:
            parts.append(absent)
        else:
            missing = [c for c in cpus if c not in facts[key]]
            parts.append(f"{_which(missing, cpus)}not {key}" if missing else key)
    parts.append(facts.get("preempt") or "preemption unknown")
    deep = [d for c in cpus if (d := per.get(c, {}).get("idle_deepest_us")) is not None]
    driver = facts.get("idle_driver") or "unknown"
    parts.append(f"idle {driver} (deepest {max(deep)} µs)" if deep else f"idle {driver} (states unknown)")
    govs = sorted({g for c in cpus if (g := per.get(c, {}).get("governor")) is not None})
    parts.append(f"governor {'/'.join(govs)}" if govs else "governor unknown (no cpufreq)")
    n = facts.get("irqs")
    parts.append("IRQs unknown" if n is None else f"{n} IRQ{'s' if n != 1 else ''}")
    return f"{cpus_text(cpus)}: " + ", ".join(parts)


def report(section: dict, root: str = "/") -> dict:
    """realtime.apply's record of the control core: {"knob": "control_core", "requested": cpu_affinity,
    "applied": nothing lacks, "detail", "facts", "lacks"}; not requested without cpu_affinity. Never raises
    for what the files say."""
    cpus = section.get("cpu_affinity")
    r = {"knob": KNOB, "requested": None, "applied": False, "detail": "not requested (no cpu_affinity)",
         "facts": None, "lacks": []}
    if not cpus:
        return r
    try:
        facts = read_facts(cpus, root)
    except (TypeError, ValueError) as e:  # apply() never raises: a section that bypassed the schema is reported
        r.update(requested=cpus, detail=str(e))
        return r
    missing = lacks(facts, cpus, section.get("cpu_dma_latency_us"))
    shares = "shares its core" if len(set(cpus)) == 1 else "share their cores"
    detail = (f"{cpus_text(cpus)} {shares}: {'; '.join(missing)} ({DOC})" if missing
              else describe(facts, cpus))
    r.update(requested=list(cpus), applied=not missing, detail=detail, facts=facts, lacks=missing)
    return r
