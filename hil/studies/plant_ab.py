"""What the realistic actuators change: the paper and experiment scenarios, smooth and previous, on the
`ideal` and `xm430` plants (lock-step, the scenario's seed), as the markdown table of docs/hil.md.

    python -m hil.studies.plant_ab [--write docs/hil.md] [--json]

"jump at switch" is the largest change of the commanded u across a tick at which the mode changed (± one
tick, the metrics `jump_at_switch_*`); "whole-run max" the metrics `max_jump_*`; lateral slip the grounded
wheels' lateral slip over their travel; plant margin the plant's own least support margin.
"""
from __future__ import annotations

import argparse
import json
import sys

from hil.run.options import RunOptions
from hil.run.runner import HilRun
from hil.run.scenario import load_scenario
from hil.world.plant_params import plant_params

BEGIN, END = "<!-- ab -->", "<!-- /ab -->"
HEADER = ("| scenario | controller | plant | head error max / rms [mm] | jump at switch φ̇ / ρ̇ | whole-run max jump "
          "φ̇ / ρ̇ | lateral slip | plant margin min [m] | tips |\n|---|---|---|---|---|---|---|---|---|")
CASES = [(s, c, p) for s in ("paper", "experiment") for c in ("smooth", "previous") for p in ("ideal", "xm430")]


def run_case(scenario: str, controller: str, preset: str) -> dict:
    """One lock-step run of a shipped scenario on the `preset` plant (the scenario's own plant keys kept)."""
    sc = load_scenario(scenario)
    sc.plant = plant_params({"preset": preset, "mu": sc.plant.mu, "substep_hz": sc.plant.substep_hz})
    return HilRun(sc, RunOptions(controller=controller, progress=False, keep_series=True)).run()


def row(scenario: str, controller: str, preset: str, m: dict) -> str:
    def f(key, fmt="{:.3f}"):
        v = m.get(key)
        return "–" if v is None else fmt.format(v)

    slip = m.get("slip") or {}
    lat = slip.get("lateral_slip_ratio")
    lat = None if lat is None else 100.0 * lat
    return (f"| {scenario} | {controller} | {preset} | {1e3 * m['head_error_max_m']:.2f} / {1e3 * m['head_error_rms_m']:.2f}"
            f" | {f('jump_at_switch_phi_dot')} / {f('jump_at_switch_rho_dot')} | {f('max_jump_phi_dot')} / "
            f"{f('max_jump_rho_dot')} | {'–' if lat is None else f'{lat:.2f} %'} | {f('stability_margin_plant_min_m', '{:.4f}')}"
            f" | {len(m.get('tip_events') or [])} |")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m hil.studies.plant_ab", description=__doc__.splitlines()[0])
    ap.add_argument("--write", metavar="MD", help="replace the table between the <!-- ab --> markers of this file")
    ap.add_argument("--json", action="store_true", help="print the runs' metrics as one JSON object")
    a = ap.parse_args(argv)
    rows, out = [], {}
    for s, c, p in CASES:
        m = run_case(s, c, p)
        out[f"{s}/{c}/{p}"] = {k: m.get(k) for k in ("head_error_max_m", "head_error_rms_m", "jump_at_switch_phi_dot",
                                                      "jump_at_switch_rho_dot", "max_jump_phi_dot", "max_jump_rho_dot",
                                                      "slip", "stability_margin_plant_min_m", "tip_events", "final_state")}
        rows.append(row(s, c, p, m))
        print(rows[-1], file=sys.stderr)
    table = HEADER + "\n" + "\n".join(rows)
    if a.write:
        with open(a.write) as f:
            text = f.read()
        i, j = text.index(BEGIN) + len(BEGIN), text.index(END)
        from amrd.atomicfile import write_atomic

        write_atomic(a.write, (text[:i] + "\n" + table + "\n" + text[j:]).encode())
    print(json.dumps(out, default=float) if a.json else table)
    return 0


if __name__ == "__main__":
    sys.exit(main())
