"""The commissioning report as text, and the calibrated build written as a NEW file (never the operator's)."""
from __future__ import annotations

import difflib
from pathlib import Path

import yaml

from amrd.atomicfile import write_atomic


def text(out: dict) -> str:
    lines = []
    res = out.get("result", {})
    lines.append(f"commissioning: {'CLEAN' if out['clean'] else 'FINDINGS'}  ({res.get('duration_s', 0):.2f} s of "
                 f"test motion{', aborted: ' + res['aborted'] if res.get('aborted') else ''})")
    lines.append("seg  node exp/found  wheels exp/found  ver  yaw off [rad]  fb gain  head  sign enc/mot  "
                 "wheel signs  lift/ground [s] (build)")
    for r in out["table"]:
        if "yaw_offset_rad" not in r:
            lines.append(f"{r['segment']:>3}  {r['node_expected']:>4}/{'-':<5}  not measured")
            continue
        ws = ",".join(f"{w['wheel']}:{w['sign']:+d}" for w in r["wheels"]) or "-"
        head = "-" if r["head_response"] is None else f"{r['head_response']:.2f}"
        lift = "-" if r["lift_s"] is None else f"{r['lift_s']:.2f}"
        gnd = "-" if r["ground_s"] is None else f"{r['ground_s']:.2f}"
        lines.append(f"{r['segment']:>3}  {r['node_expected']:>4}/{r['node_found']:<5}  {r['wheels_expected']:>6}/"
                     f"{r['wheels_found']!s:<9}  {r['version']!s:>3}  {r['yaw_offset_rad']:+13.4f}  "
                     f"{r['yaw_feedback_gain']:7.3f}  {head:>4}  {r['yaw_sign']:+d}/{r['yaw_motor_sign']:+d}         "
                     f"{ws:<11}  {lift}/{gnd} ({r['pitch_expected_s']:g})")
    kept = [str(r["segment"]) for r in out["table"] if r.get("placed_by_pose") is False and r.get("head_response")
            is not None]
    if kept:  # with a pose: joints whose head response is below C_MIN or within the held joints' play
        lines.append(f"segments {', '.join(kept)}: head response too small to place them (below the minimum or "
                     f"within the held joints' play): their nodes are taken where the build puts them")
    lines.append("findings:" if out["findings"] else "findings: none")
    for f in out["findings"]:
        lines.append(f"  - [{f['kind']}] {f['text']}")
    return "\n".join(lines)


def calibrated_text(old: str, label: str, calibration: dict) -> tuple[str, str]:
    """(new file text, unified diff against `old`): the operator's text kept line for line (comments too) with
    its top-level `calibration:` block, if any, replaced by the measured one at the end of the file."""
    lines = old.splitlines(True)
    keep, inside = [], False
    for ln in lines:
        top = bool(ln.strip()) and not ln[0].isspace() and not ln.startswith("#")
        if top:
            inside = ln.startswith("calibration:")
        if not inside:
            keep.append(ln)
    while keep and not keep[-1].strip():
        keep.pop()
    if keep and not keep[-1].endswith("\n"):
        keep[-1] += "\n"
    block = yaml.safe_dump({"calibration": calibration}, sort_keys=False, default_flow_style=None, width=100)
    new = "".join(keep) + "\n# measured by amrctl commission (docs/commissioning.md)\n" + block
    doc_old, doc_new = yaml.safe_load(old) or {}, yaml.safe_load(new)
    doc_old["calibration"] = calibration
    if doc_new != doc_old:  # a layout the line filter cannot keep (e.g. a flow-style document): dump it whole
        new = "# " + label + " with the calibration measured by amrctl commission\n" + yaml.safe_dump(
            doc_old, sort_keys=False, default_flow_style=None)
    diff = "".join(difflib.unified_diff(lines, new.splitlines(True), label, "calibrated"))
    return new, diff


def calibrated_document(build_path: str | Path, calibration: dict) -> tuple[str, str]:
    """(new file text, unified diff against the operator's file): the file with its calibration section replaced."""
    src = Path(build_path)
    return calibrated_text(src.read_text(), str(src), calibration)


def write_new(path: str | Path, body: str) -> None:
    """Write `body` to a file that must not exist yet (FileExistsError otherwise), atomically: the name
    appears with the whole calibrated build or not at all."""
    write_atomic(path, body, replace=False)
