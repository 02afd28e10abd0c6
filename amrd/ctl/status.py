"""What amrctl prints of a reply: `status`'s summary (everything is in `status --json`), a command's result
(YAML, or "ok" for an empty one)."""
from __future__ import annotations

from amrd.ctl.faults import group_faults
from amrd.ctl.nodes import healthy as node_healthy

__all__ = ["status_summary", "status_value", "print_result", "yaml_text"]


def yaml_text(doc) -> str:
    import yaml

    return yaml.safe_dump(doc, sort_keys=False, allow_unicode=True, default_flow_style=None, width=100).rstrip()


def print_result(result, out) -> None:
    if result in (None, {}, []):
        print("ok", file=out)
    elif isinstance(result, (dict, list)):
        print(yaml_text(result), file=out)
    else:
        print(result, file=out)


def status_summary(r: dict) -> list[str]:
    """A readable summary of the daemon's status reply (everything is in `status --json`)."""
    if not isinstance(r, dict):
        return [str(r)]
    from amrd.ctl.monitor import timing_line

    r = dict(r)
    head = str(r.pop("state", "?"))
    build, rate = r.pop("build", None), r.pop("rate_hz", None)
    if build is not None:
        head += f"   (build {build}" + (f", {rate:g} Hz" if isinstance(rate, (int, float)) else "") + ")"
    rows = [("state", head)]
    faults = r.pop("faults", [])
    rows.append(("faults", "; ".join(group_faults(faults)) if faults else "none"))
    nodes = r.pop("nodes", None)
    if isinstance(nodes, list) and nodes:
        ok = sum(1 for x in nodes if isinstance(x, dict) and node_healthy(x))
        rows.append(("nodes", f"{ok} of {len(nodes)} answering (amrctl nodes)"))
    for k in ("stop_reason", "fault_reason"):
        if r.get(k):
            rows.append((k.replace("_", " "), str(r[k])))
        r.pop(k, None)
    if "mode" in r:
        mode, label, lifted = r.pop("mode"), r.pop("mode_label", None), r.pop("lifted", None)
        axes = [str(i + 1) for i, x in enumerate(lifted or []) if x]
        rows.append(("mode", f"{mode}" + (f" ({label})" if label else "") + f", lifted axes: {', '.join(axes) or 'none'}"))
    if "pose_seq" in r or "pose_age_s" in r:
        seq, age = r.pop("pose_seq", None), r.pop("pose_age_s", None)
        rows.append(("pose", "none received" if seq is None else
                     f"seq {seq}, age {age:.3f} s" if isinstance(age, (int, float)) else f"seq {seq}"))
    pc = r.pop("pose_clock", None)
    if isinstance(pc, dict) and isinstance(pc.get("offset_s"), (int, float)):
        rows.append(("pose clock", f"source {'behind' if pc['offset_s'] >= 0 else 'ahead'} by {abs(pc['offset_s']):.3f} s "
                                   f"(spread {status_value(pc.get('spread_s'))} s, corrected {status_value(pc.get('applied_s'))} s, "
                                   f"{pc.get('samples')} samples in {status_value(pc.get('window_s'))} s)"))
    for k in ("trajectory", "selection"):
        if isinstance(r.get(k), dict):
            rows.append((k, ", ".join(f"{kk} {status_value(vv)}" for kk, vv in r.pop(k).items())))
    if isinstance(r.get("timing"), dict):
        rows.append(("timing", timing_line(r.pop("timing"))))
    kinds = r.pop("tick_kinds", None)
    if isinstance(kinds, dict) and isinstance(kinds.get("tail"), dict):
        from amrd.runtime.ticksplit import kinds_text  # what the tick's p99 is made of

        try:
            rows.append(("tick kinds", kinds_text(kinds)))
        except (KeyError, TypeError, ValueError):  # a reply of another version: shown as it is
            rows.append(("tick kinds", status_value(kinds)))
    counters = r.pop("counters", None)
    if isinstance(counters, dict):
        nz = [f"{k} {v}" for k, v in counters.items() if v]
        rows.append(("counters", ", ".join(nz) + " (others 0)" if nz else "all 0"))
    rt = r.pop("realtime", None)
    if isinstance(rt, list):
        missed = [f"{x.get('knob')}: {x.get('detail')}" for x in rt
                  if isinstance(x, dict) and x.get("requested") and not x.get("applied")]
        rows.append(("realtime", "; ".join(missed) + " (not applied)" if missed else "as requested"))
    ip = r.pop("interpreter", None)
    if isinstance(ip, dict):  # "python  3.11.2 static (/usr/bin/python3.11)", and the note of a shared build
        rows.append(("python", f"{ip.get('version')} {ip.get('build')} ({ip.get('executable')})"
                               + (f": {ip['note']}" if ip.get("note") else "")))
    rows += [(k, status_value(v)) for k, v in r.items()]
    w = max(len(k) for k, _ in rows)
    return [f"  {k:<{w}}  {v}" for k, v in rows]


def status_value(v) -> str:
    """A value of the status summary: floats to 4 significant digits without exponents from 100 on (as the
    timing row), lists and documents inline."""
    from amrd.ctl.monitor import figure

    if isinstance(v, float):
        return figure(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(status_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{k}: {status_value(x)}" for k, x in v.items()) + "}"
    return str(v)

