"""The fields of a build file: every section and key, its type, range, default and meaning (`SCHEMA`),
checked one at a time by `amrd.build.schema.validate`; the checks across fields are in
`amrd.build.checks`, the `Build` type in `amrd.build.config`."""
from __future__ import annotations

from pathlib import Path
from amrd.build.calibration import sign_problem
from amrd.build.endpoints import endpoint_problem
from amrd.build.keyspace import robot_name_problem
from amrd.build.schema import F, L, M


def _positive(v: float) -> str | None:
    return None if v > 0.0 else f"got {v!r}, expected a time > 0 s"


#: CAN trace formats (python-can message writers amrd.io.can.link opens through can.Logger)
TRACE_SUFFIXES = (".asc", ".blf", ".csv", ".log", ".trc")


def _check_trace_suffix(path: str) -> str | None:
    suffix = Path(path).suffix.lower()
    if suffix in TRACE_SUFFIXES:
        return None
    return (f"got {path!r}: unknown trace format {suffix or '(no extension)'!r}; "
            f"expected a file name ending in one of {', '.join(TRACE_SUFFIXES)}")


SCHEMA = M(
    {
        "name": F("str", doc="build name"),
        "description": F("str", "", doc="free text: what this build is"),
        "geometry": M(
            {
                "n": F("int", min=2, max=32, doc="number of yaw joints / wheel axes"),
                "l": F("float", min=1e-3, max=2.0, doc="link half-length [m]"),
                "r_w": F("float", min=1e-3, max=1.0, doc="wheel radius [m]"),
                "tread": F("float", min=1e-3, max=2.0, doc="distance between the two wheels of an axis [m]"),
                "active_wheels": L(
                    M(
                        {
                            "axis": F("int", min=1, max=32, doc="wheel axis j_k (1-based)"),
                            "l_w": F("float", min=-2.0, max=2.0, doc="lateral offset l_wk [m], + to the left"),
                        }
                    ),
                    doc="one entry per active wheel",
                ),
            }
        ),
        "mass": M(
            {
                "head_kg": F("float", 0.0, min=0.0, max=100.0, doc="mass of the head [kg], at its centre"),
                "segment_kg": F("any", doc="mass of each segment [kg]: a number or a list of n numbers"),
                "cog_offset_m": F("float", 0.0, min=-1.0, max=1.0,
                                  doc="CoG of each segment along its link, from the axis, + toward the head"),
            }
        ),
        "limits": M(
            {
                "joint_rate": F("float", min=1e-3, max=50.0, doc="max |phi_dot| [rad/s]"),
                "wheel_rate": F("float", min=1e-3, max=500.0, doc="max |rho_dot| [rad/s]"),
                "joint_angle": F("float", 1.57, min=0.1, max=3.14, doc="max |phi| [rad]"),
                "pitch_transition_s": F("float", 0.15, min=0.0, max=10.0, check=_positive,
                                        doc="time the pitch servo takes to lift or lower a wheel axis [s]"),
            }
        ),
        "control": M(
            {
                "rate_hz": F("float", 100.0, min=1.0, max=2000.0, doc="control rate [Hz]: one tick every 1 / rate_hz s"),
                "dT": F("float", 1.0, min=0.05, max=60.0, doc="mode switching period Delta T [s]"),
                "K": L(F("float", min=0.0, max=100.0), [1.0, 1.0, 1.0], length=3,
                       doc="main-task gain K = diag(K_x, K_y, K_theta) of eq (18) [1/s]"),
                "controller": F("str", "smooth", choices=("smooth", "previous"),
                                doc="smooth = eq (21) with the kappa schedule; previous = eq (17)"),
                "lift_sequence": F("str", "centred", choices=("centred", "at_switch"),
                                   doc="when the pitch servos move around t_k: centred = each changing axis is "
                                       "commanded limits.pitch_transition_s / 2 before t_k so its support changes "
                                       "when the constraint rows do; at_switch = at t_k (docs/hil.md, Lift "
                                       "transitions)"),
                "obstacle_distance": F("str", "body", choices=("axis", "body"),
                                       doc="the distance d_ik of the cost V = sum 1/d_ik (eq 29): axis = from wheel "
                                           "axis point i (the paper's); body = from segment i's centre line (the "
                                           "link of length 2l through axis point i), the part an obstacle can "
                                           "touch; both less the obstacle's radius (docs/design.md §Inputs)"),
                "kappa": M(
                    {
                        "shape": F("str", "auto", choices=("auto", "cosine", "constant"),
                                   doc="auto = cosine for smooth, constant for previous"),
                        "c": F("float", 1.0, min=0.0, max=1e3, doc="amplitude of kappa"),
                    },
                    {},
                ),
            },
            {},
        ),
        "modes": M(
            {
                "table": F("str", "reduced", choices=("reduced", "full", "grounded"),
                           doc="the modes the selection chooses from: reduced (modes.reduced), full (every "
                               "admissible mode), grounded (the all-grounded mode alone)"),
                "reduced": L(L(F("int", min=1, max=32)), None, nullable=True,
                             doc="list of lifted-axis sets (1-based); default: all grounded + each adjacent pair"),
            },
            {},
        ),
        "selection": M(
            {
                "prediction_dt": F("float", 0.125, min=1e-3, max=10.0, doc="prediction step [s]"),
                "phi": F("str", "none", choices=("none", "V"), doc="terminal cost varphi"),
                "gamma": F("str", "V", choices=("none", "V"), doc="running cost Gamma"),
                "cost": F("str", "obstacle_avoidance", choices=("obstacle_avoidance",),
                          doc="the sub-task cost V: sum over axes and obstacles of 1 / d_ik (eq 29)"),
                "rank_tol": F("float", 1e-6, min=0.0, max=1.0, doc="min s for a mode to count as full rank"),
                "integrator": F("str", "heun", choices=("euler", "heun"),
                                doc="prediction integrator of phi (w is exact): euler (1st order) or heun (2nd order, "
                                    "two evaluations per step); J by the trapezoid rule on the step poses"),
                "check_dt": F("float", None, min=1e-3, max=10.0, nullable=True,
                              doc="interval of the static-stability checks along the prediction [s] (at "
                                  "t_k + j check_dt and at t_k + dT; the constraint, independent of the "
                                  "prediction step; null = every prediction step)"),
                "strategy": F("str", "exhaustive", choices=("exhaustive", "beam"),
                              doc="exhaustive: predict every candidate of the table; beam: grow/shrink the lifted "
                                  "set one axis at a time from all-grounded and the current mode, keeping the "
                                  "beam_width best (full tables only; for n >= 10)"),
                "beam_width": F("int", 6, min=1, max=4096, doc="modes kept per round of the beam search"),
                "beam_rounds": F("int", 4, min=1, max=64, nullable=True,
                                 doc="max rounds of the beam search (null = n)"),
                "beam_screen_dt": F("float", 0.125, min=1e-3, max=10.0, nullable=True,
                                    doc="the beam's rounds rank candidates with a cheaper prediction (this step, "
                                        "explicit Euler, stability at the same check instants); the final ranking "
                                        "re-predicts the best beam_final of them with the default prediction "
                                        "(null = the default prediction throughout)"),
                "beam_final": F("int", 16, min=1, max=4096,
                                doc="screened candidates re-ranked with the default prediction at the end of a "
                                    "beam search with beam_screen_dt"),
                "practicality": M(
                    {
                        "max_lifted": F("int", None, min=0, max=32, nullable=True,
                                        doc="at most that many axes lifted at once (null = no bound)"),
                        "liftable": L(F("int", min=1, max=32), None, nullable=True,
                                      doc="only these axes (1-based) may lift (null = every axis)"),
                        "max_changed": F("int", None, min=0, max=32, nullable=True,
                                         doc="max axes that change state between consecutive modes"),
                    },
                    {},
                ),
            },
            {},
        ),
        "stability": M(
            {
                "enabled": F("bool", True, doc="static stability: the selection's constraint (28) and the tick's guard"),
                "margin_m": F("float", 0.005, min=0.0, max=1.0,
                              doc="the tick's stability guard grounds every axis when the CoG margin of the measured "
                                  "state in the current mode is not above this [m]"),
                "selection_cushion_m": F("float", 0.003, min=0.0, max=1.0,
                                         doc="the selection requires margin_m plus this at its check instants [m]: "
                                             "room for the prediction's error and the dips between check instants, "
                                             "so that a selected mode does not trip the guard"),
            },
            {},
        ),
        "safety": M(
            {
                "pose_timeout_s": F("float", 0.2, min=0.001, max=10.0,
                                    doc="controlled stop when no fresh pose came for this long while RUNNING [s]"),
                "pose_clock_skew_s": F("float", 0.05, min=0.0, max=10.0,
                                       doc="offset between the mocap host's and the robot's clocks taken as "
                                           "synchronised: beyond it the estimated offset is corrected [s]"),
                "pose_clock_window_s": F("float", 5.0, min=0.1, max=600.0,
                                         doc="the pose source's clock offset is the minimum of arrival - stamp over "
                                             "this window of samples [s]"),
                "pose_clock_offset_max_s": F("float", 5.0, min=0.0, max=3600.0,
                                             doc="a pose source whose clock is further off than this is refused "
                                                 "(every pose stale) [s]"),
                "max_pose_jump_m": F("float", 0.05, min=1e-4, max=10.0,
                                     doc="controlled stop when a pose sample jumps farther from the last accepted one [m]"),
                "max_pose_jump_rad": F("float", 0.5, min=1e-4, max=6.3,
                                       doc="the same for the head's attitude [rad]"),
                "singularity_min": F("float", 1e-3, min=0.0, max=1.0,
                                     doc="s = sigma_min / sigma_max of A_sigma below this: every axis grounded; still "
                                         "below it all grounded: controlled stop"),
                "feedback_timeout_s": F("float", 0.1, min=0.001, max=10.0,
                                        doc="a node's joint feedback older than this is missing (FAULT nodeK_feedback) [s]"),
                "loop_stall_s": F("float", 0.1, min=0.001, max=10.0, nullable=True,
                                  doc="controlled stop (reason 'loop stalled N ms') when a tick while RUNNING comes "
                                      "more than this after one period past the previous tick: the robot ran that "
                                      "long uncontrolled [s]; the default is feedback_timeout_s's, the silence a "
                                      "node is allowed; null = off"),
                "heartbeat_timeout_s": F("float", 0.5, min=0.01, max=60.0,
                                         doc="no Heartbeat from a node for this long: FAULT nodeK_heartbeat [s]"),
                "can_tx_error_limit": F("int", 10, min=1, max=100000,
                                        doc="consecutive failed CAN sends (ENOBUFS, bus errors) before a fault"),
                "can_tx_failure_rate": F("float", 0.2, min=0.001, max=1.0,
                                         doc="fault can_tx_rate when more than this fraction of the CAN sends of "
                                             "the last can_tx_failure_window_s failed"),
                "can_tx_failure_window_s": F("float", 1.0, min=0.01, max=60.0,
                                             doc="the window of safety.can_tx_failure_rate [s]"),
                "feedback_missed_syncs": F("int", None, min=1, max=100000, nullable=True,
                                           doc="a node is missing (nodeK_feedback) when it has not answered this "
                                               "many consecutive Syncs the daemon sent; null = feedback_timeout_s "
                                               "x control.rate_hz (10 at 0.1 s and 100 Hz)"),
            },
            {},
        ),
        "can": M(
            {
                "interface": F("str", "socketcan", doc="python-can interface (socketcan on the robot)"),
                "channel": F("str", "can0", doc="python-can channel, e.g. can0"),
                "bitrate": F("int", 1_000_000, min=10_000, max=1_000_000,
                             doc="nominal (arbitration) bitrate [bit/s]"),
                "fd": F("bool", False, doc="CAN FD, protocol version 2 (firmware_protocol/amr_fd.dbc): one broadcast "
                                           "SyncCommand per tick, one Feedback per node; false = classic CAN, "
                                           "protocol 1"),
                "data_bitrate": F("int", 5_000_000, min=1_000_000, max=10_000_000,
                                  doc="CAN FD data-phase bit rate (bit-rate switching; can.bitrate is the "
                                      "arbitration rate); used only with can.fd"),
                "node_ids": L(F("int", min=1), None, nullable=True,
                              doc="node id per segment; default 1..n (the protocol's range: amrd.cli.check)"),
                "buses": L(
                    M(
                        {
                            "channel": F("str", doc="python-can channel of this bus, e.g. can1"),
                            "nodes": L(F("int", min=1), doc="the node ids wired to this bus"),
                        }
                    ),
                    None,
                    nullable=True,
                    doc="the robot on several buses (one python-can bus per channel, interface and bit rates "
                        "from this section; can.channel unused): each node id on exactly one bus; null = one "
                        "bus, can.channel",
                ),
                "command_timeout_ticks": F("int", 10, min=1, max=255,
                                           doc="a node stops its motors after this many Syncs without a command"),
                "trace": F("str", None, nullable=True, check=_check_trace_suffix,
                           doc="CAN trace file (" + "/".join(TRACE_SUFFIXES) + ") or null"),
                "rx_budget": F("float", 0.25, min=0.01, max=0.9,
                               doc="wall time spent draining the CAN receive queue per tick, as a fraction of "
                                   "the control period"),
                "rx_overload_ticks": F("int", 10, min=1, max=100000,
                                       doc="fault can_rx_overload after this many consecutive ticks whose drain "
                                           "ended with frames left or read a frame older than "
                                           "safety.feedback_timeout_s"),
                "foreign_master_hold_s": F("float", 1.0, min=0.0, max=600.0,
                                           doc="can_foreign_master / can_foreign_estop stay active this long after "
                                               "the last host frame (Sync, Command, EStop, Reset) this daemon did "
                                               "not send"),
            },
            {},
        ),
        "calibration": M(
            {
                "verified": F("bool", False, doc="false: the daemon refuses start unless start {\"force\": true}"),
                "source": F("str", "", doc="what measured it (amrctl commission) and when"),
                "node_ids": L(F("int", min=1), None, nullable=True,
                              doc="measured node id per segment (replaces can.node_ids in the CAN link)"),
                "yaw_sign": L(F("int", check=sign_problem), None, nullable=True,
                              doc="per segment: encoder sign, phi = yaw_sign (raw - yaw_offset_rad)"),
                "yaw_offset_rad": L(F("float", min=-3.1416, max=3.1416), None, nullable=True,
                                    doc="per segment: raw encoder reading at phi = 0 [rad]"),
                "yaw_motor_sign": L(F("int", check=sign_problem), None, nullable=True,
                                    doc="per segment: raw yaw-rate command = yaw_motor_sign x phi_dot command"),
                "wheel_sign": L(F("int", check=sign_problem), None, nullable=True,
                                doc="per active wheel: raw wheel rate / angle = wheel_sign x rho"),
                "pitch_lift_s": L(F("float", min=0.0, max=60.0), None, nullable=True,
                                  doc="per segment: measured LIFTING -> LIFTED time [s] (informative)"),
                "pitch_ground_s": L(F("float", min=0.0, max=60.0), None, nullable=True,
                                    doc="per segment: measured GROUNDING -> GROUNDED time [s] (informative)"),
                "unverified": L(F("str"), [], doc="what commissioning could not establish"),
            },
            None,
            nullable=True,
        ),
        "zenoh": M(
            {
                "robot": F("str", "amr1", check=robot_name_problem, doc="robot name R in the key space amr/R/..."),
                "mode": F("str", "peer", choices=("peer", "client"), doc="zenoh session mode"),
                "connect": L(F("str", check=endpoint_problem), [],
                             doc="routers (client: the first that answers, the next on loss) or peers to connect to"),
                "listen": L(F("str", check=endpoint_problem), [], doc="zenoh endpoints to listen on, e.g. tcp/127.0.0.1:7447"),
                "reconnect_max_s": F("float", 1.0, min=0.01, max=600.0,
                                     doc="longest wait between two attempts to reopen a connect endpoint"),
                "multicast_scouting": F("bool", False, doc="zenoh multicast scouting (off: explicit endpoints only)"),
                "config_file": F("str", None, nullable=True, doc="zenoh JSON5 config, applied first"),
                "telemetry_hz": F("float", 20.0, min=0.1, max=1000.0,
                                  doc="telemetry rate [Hz], sent on whole ticks (every rate_hz / telemetry_hz)"),
            },
            {},
        ),
        "realtime": M(
            {
                "sched_fifo_priority": F("int", 0, min=0, max=99, doc="0 = do not request SCHED_FIFO"),
                "zenoh_fifo_priority": F("int", 0, min=0, max=99,
                                         doc="SCHED_FIFO for zenoh's threads (the pose's receive and callback "
                                             "threads); 0 = off; below sched_fifo_priority"),
                "helper_fifo_priority": F("int", 0, min=0, max=99,
                                          doc="SCHED_FIFO for the daemon's own threads that take the interpreter lock "
                                              "(the telemetry publisher), on the CPUs other than the control thread's, "
                                              "while the control thread is SCHED_FIFO (kept below it): a thread preempted "
                                              "by ordinary load while it holds the lock holds the loop up; 0 = off "
                                              "(on a quiet host it missed no fewer periods: amrd.bench.missed)"),
                "helper_cpus": F("str", "any", choices=("any", "loop", "others"),
                                 doc="CPUs of the daemon's own threads that take the interpreter lock (telemetry "
                                     "publisher, zenoh publisher / reply, the pose and obstacle callbacks): any "
                                     "(as started), loop (cpu_affinity's; recommended with cpu_affinity: "
                                     "they run while the control thread sleeps or waits for the lock, never beside "
                                     "other load) or others (the CPUs other than cpu_affinity's)"),
                "lock_memory": F("bool", False, doc="mlockall(MCL_CURRENT | MCL_FUTURE) at start-up: the daemon's "
                                                    "pages are never paged out (lock_memory_pages says which)"),
                "lock_memory_pages": F("str", "touched", choices=("touched", "all"),
                                       doc="with lock_memory: touched (MCL_ONFAULT: each page locked once the process "
                                           "uses it; what it never touches, e.g. most of numba's LLVM library, is not "
                                           "made resident) or all (every mapping faulted in and locked at start-up: "
                                           "the RSS ~2.5x, 450 against 180 MB in the HIL's process)"),
                "cpu_affinity": L(F("int", min=0, max=1023), None, nullable=True,
                                  doc="CPUs of the control thread (os.sched_setaffinity; null = any)"),
                "freeze_gc": F("bool", True, doc="gc.collect() then gc.freeze() after start-up"),
                "switch_interval_s": F("float", 0.0002, min=1e-5, max=0.1, nullable=True,
                                       doc="the interpreter's thread switch interval (sys.setswitchinterval): "
                                           "the longest the control thread waits for the interpreter lock "
                                           "another thread holds; null = Python's (5 ms)"),
                "cpu_dma_latency_us": F("int", None, min=0, max=1_000_000, nullable=True,
                                        doc="PM QoS CPU latency request held while the loop runs (/dev/cpu_dma_latency): "
                                            "keeps every CPU out of idle states with a longer exit latency [us]; "
                                            "0 = never idle-halt; null = not requested"),
                "wake_early_s": F("float", 5e-05, min=0.0, max=0.001,
                                  doc="the loop's sleep ends this long before each deadline and the rest is waited "
                                      "by yielding the CPU (the timer's own wake-up lateness taken back); 0 = off"),
                "selection_worker": F("str", "process", choices=("process", "thread", "inline"),
                                      doc="where the selection runs: a process of its own, a thread, or inline in the tick"),
                "selection_cpu": L(F("int", min=0, max=1023), None, nullable=True,
                                   doc="CPUs of the selection worker process (keep it off the control thread's)"),
                "selection_nice": F("int", 10, min=-20, max=19,
                                    doc="nice of the selection worker process (SCHED_OTHER); applied when permitted"),
                "selection_lead_s": F("float", 0.2, min=0.0, max=60.0,
                                      doc="submit the selection for t_k at t_k - lead, from the state predicted to t_k (at least "
                                          "one control period, less than control.dT)"),
                "selection_wait": F("bool", False,
                                    doc="at t_k wait for the selection result (deterministic lock-step runs)"),
                "selection_wait_timeout_s": F("float", 5.0, min=0.0, max=600.0,
                                              doc="with selection_wait: the longest wait for a result at t_k [s]"),
                "phase_lock": F("bool", True, doc="shift the tick's phase so it falls shortly after the expected "
                                                   "pose arrival (amrd.runtime.phaselock; real time only)"),
                "phase_lock_margin_s": F("float", 0.0005, min=0.0, max=0.1,
                                         doc="the tick this long after the pose's expected receipt"),
                "phase_lock_gain": F("float", 0.2, min=0.001, max=1.0, doc="fraction of a pose's phase error applied"),
                "phase_lock_max_step_s": F("float", 0.0002, min=1e-6, max=0.01,
                                           doc="largest phase step per tick (ticks stay period +- this apart)"),
            },
            {},
        ),
    }
)
