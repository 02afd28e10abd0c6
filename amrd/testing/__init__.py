"""Stand-ins shared by the tests, the bench (`amrd bench`) and the adversary scripts; nothing in the daemon
imports this package.

* `standin`: `StandInPlant`, the minimal kinematic stand-in robot (reference nodes on a python-can bus).
* `lockstep`: `LockStep`, the real daemon + the stand-in plant + an in-process pose input on a stepped
  clock (deterministic), `standin_build`, a shipped build on a fresh virtual CAN channel, and `events_within`,
  a selector's journal lines once a lost worker's reaper has appended them.
* `buses`: bus doubles and helpers: `drain`, `FlakyBus` (send fails every k-th call), `virtual_channel`,
  `opened_link` (a CanLink and a peer bus on one virtual channel) and `command` (an actuator command with
  every axis alike).
* `socketbus`: `SocketBus`, the cross-process stand-in CAN bus (an unnamed AF_UNIX socket pair) between the
  daemon's process and the bench's plant process or the HIL's nodes' process.
* `inprocess`: `run_main`, a console script's main(argv) run in this process (exit code, stdout, stderr).
"""
