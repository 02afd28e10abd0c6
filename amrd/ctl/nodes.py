"""`amrctl nodes`: one row per CAN node, from the daemon's status (`nodes`, what its CAN link knows): node id,
segment, bus, state, protocol version, heartbeat and feedback age, error code, the node's counters since the
daemon started (Feedback frames received, Syncs missed, bad frames on its ids, heartbeat gaps, fault and error
reports: where a bad connector or node shows), fault bits; like `ros2 control list_hardware_components`.
`--json`: the rows as a JSON list. A counter an older daemon does not send is shown as `-`.

Exit codes: 0 every node answers (heartbeat and feedback) in a state that is not FAULT / ESTOP; 1 otherwise
(the row says which), 3 no daemon. The counters do not change the exit code: they are for finding the cause.
"""
from __future__ import annotations

import json

from amrd.ctl.link import EXIT_ERR, EXIT_OK

COLUMNS = (("node", "node"), ("segment", "seg"), ("bus", "bus"), ("state", "state"), ("protocol_version", "proto"),
           ("heartbeat_age_s", "heartbeat"), ("feedback_age_s", "feedback"), ("error_code", "error"),
           ("feedback_frames", "fb_rx"), ("missed_syncs", "missed"), ("bad_frames", "bad"),
           ("heartbeat_gaps", "hb_gaps"), ("fault_reports", "fault_rpt"), ("error_reports", "err_rpt"),
           ("faults", "faults"))
#: the per-node counters of the row (since the daemon started; docs/amrctl.md, nodes)
COUNTERS = ("feedback_frames", "missed_syncs", "bad_frames", "heartbeat_gaps", "fault_reports", "error_reports")


def _cell(key: str, v) -> str:
    if v is None:
        return "never" if key.endswith("_age_s") else "-"
    if key.endswith("_age_s"):
        return f"{v * 1e3:.0f} ms" if v < 10 else f"{v:.0f} s"
    return str(v) if v != "" else "-"


def rows_text(rows: list[dict]) -> list[str]:
    """The aligned table (a header line, then a line per node)."""
    table = [[h for _, h in COLUMNS]] + [[_cell(k, r.get(k)) for k, _ in COLUMNS] for r in rows]
    w = [max(len(row[c]) for row in table) for c in range(len(COLUMNS))]
    return ["  ".join(x.ljust(w[c]) for c, x in enumerate(row)).rstrip() for row in table]


def healthy(row: dict, timeout_s: float = 1.0) -> bool:
    """The node answers (a heartbeat and a feedback within timeout_s) and is not in FAULT / ESTOP."""
    hb, fb = row.get("heartbeat_age_s"), row.get("feedback_age_s")
    return (hb is not None and hb <= timeout_s and fb is not None and fb <= timeout_s
            and row.get("state") not in ("FAULT", "ESTOP", "unknown"))


def run_nodes(link, as_json: bool, out) -> int:
    status = link.command("status")
    rows = status.get("nodes") if isinstance(status, dict) else None
    if not isinstance(rows, list):
        rows = []
    if as_json:
        print(json.dumps(rows, indent=2), file=out)
    elif not rows:
        print("the daemon reports no nodes (an older amrd, or no CAN link)", file=out)
    else:
        print("\n".join(rows_text(rows)), file=out)
    return EXIT_OK if rows and all(healthy(r) for r in rows) else EXIT_ERR


def add_parser(sub) -> None:
    n = sub.add_parser("nodes", help="one row per CAN node: state, protocol, heartbeat and feedback age, error counters",
                       epilog="example: amrctl nodes   (exit 1 when a node is silent or faulted)")
    n.add_argument("--json", action="store_true", help="print the rows as JSON")


__all__ = ["run_nodes", "rows_text", "healthy", "add_parser", "COLUMNS", "COUNTERS"]
