"""Examples at the end of every amrctl verb's --help (argparse epilog)."""
from __future__ import annotations

import argparse

EXAMPLES: dict[str, tuple[str, ...]] = {
    "status": ("amrctl status",
               "amrctl -e tcp/192.168.1.20:7447 -r amr2 status --json",
               "amrctl status >/dev/null; echo $?      # 0 IDLE/RUNNING/STOPPED, 3 no daemon, 4 FAULT, 5 ESTOP"),
    "start": ("amrctl trajectory paper && amrctl start", "amrctl start --force      # calibration unverified"),
    "stop": ("amrctl stop",),
    "estop": ("amrctl estop", "amrctl reset                # then back to IDLE"),
    "reset": ("amrctl reset && amrctl status",),
    "trajectory": ("amrctl trajectory line --speed 0.02",
                   "amrctl trajectory arc --speed 0.02 --radius -0.5",
                   "amrctl trajectory --file docs/examples/s-curve.csv --path-speed 0.02 --path-frame start"),
    "config": ("amrctl config", "amrctl config --json | python3 -m json.tool"),
    "list": ("amrctl -e tcp/127.0.0.1:7447 list", "amrctl list --json"),
    "monitor": ("amrctl monitor", "amrctl monitor --duration 10 | grep state=FAULT",
                "amrctl monitor --json --duration 5 > samples.jsonl", "amrctl monitor --all"),
    "record": ("amrctl record run.jsonl --duration 60", "amrctl record run.mcap --format mcap"),
    "foxglove": ("amrctl foxglove            # then open ws://127.0.0.1:8765 in Foxglove",),
    "plot": ("amrctl plot run.jsonl --out figures/", "amrctl plot run.mcap --out figures/"),
    "commission": ("amrctl commission --build /etc/amrd/paper-n8.yaml",
                   "amrctl commission --build paper-n8 --can-interface socketcan --can-channel can0 "
                   "--out calibrated.yaml"),
    "call": ("amrctl call status", "amrctl call trajectory '{\"type\": \"line\", \"speed\": 0.02}'"),
    "hz": ("amrctl hz state", "amrctl hz event --duration 10", "amrctl hz 'amr/*/state' --window 500"),
    "echo": ("amrctl echo state --count 1", "amrctl echo state --field timing.lateness_us.p99",
             "amrctl echo event --field msg", "amrctl echo state --field w.0 --duration 5 > x.txt"),
    "nodes": ("amrctl nodes", "amrctl nodes --json | python3 -m json.tool",
              "amrctl nodes >/dev/null || echo 'a node is silent or faulted'"),
    "home": ("amrctl home                 # every joint back to 0 at a reduced rate, then IDLE",
             "amrctl home --rate 0.1"),
    "jog": ("amrctl jog 3 -0.1            # joint 3 at -0.1 rad/s for 1 s",
            "amrctl jog 3 0.1 --duration 2"),
    "completion": ("amrctl completion bash > ~/.local/share/bash-completion/completions/amrctl",
                   "source <(amrctl completion zsh)"),
}


def add_examples(sub) -> None:
    """Give each verb's parser its examples as the epilog (kept as written: RawDescriptionHelpFormatter)."""
    for verb, p in sub.choices.items():
        lines = EXAMPLES.get(verb)
        if lines:
            p.epilog = "examples:\n" + "\n".join(f"  {x}" for x in lines)
            p.formatter_class = argparse.RawDescriptionHelpFormatter
