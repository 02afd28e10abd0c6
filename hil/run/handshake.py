"""The lock-step handshake: before a tick, the daemon's zenoh link must hold the mocap's latest samples.

Sequence numbers only grow, so "holds sample k" is `seq >= k`: a newer sample that arrived meanwhile
supersedes k (with `==` the wait would then run into its timeout)."""
from __future__ import annotations

import time

POLL_S = 0.0002


def holds(net, pose_seq: int, obs_seq: int = 0) -> bool:
    """The link's latest pose is sample pose_seq or newer, and its latest obstacles obs_seq or newer
    (0: not asked)."""
    if pose_seq:
        p = net.latest_pose()
        if p is None or p.doc.get("seq", -1) < pose_seq:
            return False
    if obs_seq:
        o = net.latest_obstacles()
        if o is None or o.doc.get("seq", -1) < obs_seq:
            return False
    return True


def wait_until_held(net, pose_seq: int, obs_seq: int, timeout: float) -> bool:
    """Block until `holds` (polling every POLL_S), at most `timeout` seconds; False if it timed out."""
    end = time.monotonic() + timeout
    while not holds(net, pose_seq, obs_seq):
        if time.monotonic() > end:
            return False
        time.sleep(POLL_S)
    return True
