#!/usr/bin/env bash
# `make test` on any machine, fresh or not: the host suite and the SocketCAN (vcan) suite.
#
#   scripts/make-test.sh          (run by `make test`, after `make venv`)
#
# 1. the host's tools (scripts/vcan/setup-host.sh host: cyclictest, systemd-analyze; seconds); the project's
#    bytecode and the control kernel compiled once;
# 2. in the background, in a process group of its own, at the lowest CPU and I/O priority (nice 19, idle I/O
#    class: it takes only a CPU the tests leave idle): the guest's packages downloaded and installed
#    (setup-host.sh guest-fetch, guest: qemu, Debian's kernel, virtme-ng), beside them the host-side work the
#    guest needs (test-vcan.sh --prepare: the vcan tests' listing, the control kernel compiled for the guest),
#    then the vcan suite in its guest (make test-vcan); logs in $AMRD_TEST_LOGS (guest-setup.log,
#    guest-prep.log, vcan.log, printed when it ends);
# 3. meanwhile the host's real-time tests that measure timing (rates, latencies, jitter, pitch times) first
#    (make test-host-realtime): one at a time, each using about one of the two CPUs, the guest's
#    software-emulated boot on the other;
# 4. the background group raised to the normal priority (nice 0: a fair share beside the workers; at nice 19
#    it had all but stopped and ended 195 s after the host suite), then the host's tests that keep no
#    deadline, on two workers (make test-host-workers);
# 5. the host's real-time tests that measure no timing figure (`realtime_shared`, tests/conftest.py), on two
#    workers (make test-host-shared): they mostly wait on the wall clock;
# 6. the guest is waited for.
#    Why this order: on a fresh machine the guest's packages take a minute to arrive and install, and the
#    software-emulated guest then needs ~5 min of one CPU (boot ~75 s, its suite ~200 s); the timing tests
#    leave a CPU idle, where the guest's boot fits.
# AMRD_VCAN_BESIDE=0 runs the guest after the host suite instead (nothing beside any phase).
# Exit status: 0 only if both suites passed (and the guest could be set up). Every child is waited for.
#
# Environment: AMRD_VENV (default <repo>/.venv), AMRD_TEST_LOGS (default <repo>/out/test), MAKE,
# AMRD_VCAN_BESIDE (default 1, see 2.), and what setup-host.sh and the
# make targets read (PYTEST_ARGS, AMRD_SKIP_APT, ...).
set -uo pipefail

script_dir=$(cd -- "$(dirname -- "${BASH_SOURCE[0]}")" && pwd -P)
repo=$(cd -- "$script_dir/.." && pwd -P)
venv=${AMRD_VENV:-$repo/.venv}
logs=${AMRD_TEST_LOGS:-$repo/out/test}
make=${MAKE:-make}
beside=${AMRD_VCAN_BESIDE:-1}
cd "$repo"
mkdir -p "$logs"
log() { printf '[make-test] %s (+%ds)\n' "$*" "$SECONDS" >&2; }
children=()
trap 'for p in "${children[@]}"; do kill -- "$p" 2>/dev/null; done' INT TERM

AMRD_VENV=$venv scripts/vcan/setup-host.sh host || { log "ERROR: the host's tools could not be installed"; exit 1; }

# Bytecode: the suite starts hundreds of Python processes (the workers, daemons, HIL children, amrctl round
# trips, and the guest's, under emulation), and each compiles every project module it imports when no bytecode
# is cached: ~0.7 s of CPU per process that imports the daemon and the HIL on this machine, 10-50x that in the
# emulated guest. An environment that sets PYTHONDONTWRITEBYTECODE (CI images often do) never caches it, so the
# project's modules are compiled once here (the guest, which never writes bytecode into the shared tree, reads
# these) and the suite's own processes may cache theirs (pytest's rewritten test modules).
unset PYTHONDONTWRITEBYTECODE
"$venv/bin/python" -m compileall -q -j 2 amrd hil firmware_protocol >/dev/null ||
    log "WARNING: the project's modules could not be byte-compiled (every process compiles them)"

# The control kernel (numba) compiled for this host's CPU once, before any test: the timing tests run first
# and none of them should pay the compile (~20 s) inside a daemon's start-up.
"$venv/bin/python" -c "import amrd.control.kernel" ||
    log "WARNING: the control kernel could not be compiled beforehand (the first process compiles it)"
# The HIL plant's kernels (hil/world/*_kernel.py: compiled at import, ~6 s) likewise.
"$venv/bin/python" -c "import hil.world.geometry_kernel, hil.world.body_kernel" ||
    log "WARNING: the HIL plant's kernels could not be compiled beforehand (the first process compiles them)"

SETUP_FAILED=200   # the background job's status when the guest could not be set up
rc=0
note() { [[ $rc -ne 0 ]] || rc=$1; }   # the first failure's status is the exit status

prep=$logs/guest-prep
rm -rf -- "$prep"
if [[ $beside == 1 ]]; then
    log "setting up the SocketCAN guest in the background at nice 19, then its vcan suite (logs: ${logs#"$repo"/}/guest-setup.log, ${logs#"$repo"/}/vcan.log)"
else
    log "setting up the SocketCAN guest in the background at nice 19 (log: ${logs#"$repo"/}/guest-setup.log)"
fi
set -m   # the background job in a process group of its own: its priority is changed as one (renice -g)
(
    renice -n 19 -p "$BASHPID" >/dev/null 2>&1
    ionice -c 3 -p "$BASHPID" >/dev/null 2>&1
    AMRD_VENV=$venv scripts/vcan/setup-host.sh guest-fetch >"$logs/guest-setup.log" 2>&1 </dev/null ||
        exit "$SETUP_FAILED"
    # beside the packages' install: the vcan tests' listing and the guest's control kernel (CPU, ~30 s)
    # shellcheck disable=SC2086  # PYTEST_ARGS is a list of words, as make passes it
    AMRD_VENV=$venv scripts/vcan/test-vcan.sh --prepare "$prep" -q -rs ${PYTEST_ARGS:-} \
        >"$logs/guest-prep.log" 2>&1 </dev/null &
    prep_pid=$!
    AMRD_VENV=$venv scripts/vcan/setup-host.sh guest >>"$logs/guest-setup.log" 2>&1 </dev/null
    setup_rc=$?
    wait "$prep_pid"
    [[ $setup_rc == 0 ]] || exit "$SETUP_FAILED"
    [[ $beside == 1 ]] || exit 0
    echo "[make-test] vcan suite started (+${SECONDS}s of make test)" >"$logs/vcan.log"
    AMRD_VCAN_PREPARED=$prep "$make" --no-print-directory test-vcan >>"$logs/vcan.log" 2>&1 </dev/null
) &
guest=$!
set +m
children+=("-$guest")

"$make" --no-print-directory test-host-realtime || note $?
log "host real-time tests that measure timing: exit status so far $rc"

# The guest's job at the normal priority from here on: every thread of every process under it (qemu's vCPU
# thread among them; a nice value is a thread's own, and qemu may run in a process group of its own). Only root
# may lower a nice value: elsewhere it stays at 19 and ends after the host suite.
descendants() {  # PID and every process under it, one per line
    local all
    all=$(ps -e -o pid=,ppid=)
    local -a todo=("$1")
    while ((${#todo[@]})); do
        local p=${todo[0]}
        todo=("${todo[@]:1}")
        echo "$p"
        mapfile -t -O "${#todo[@]}" todo < <(awk -v pp="$p" '$2 == pp { print $1 }' <<<"$all")
    done
}
if kill -0 "$guest" 2>/dev/null; then
    raised=0 threads=0
    for p in $(descendants "$guest"); do
        for t in /proc/"$p"/task/*; do
            t=${t##*/}
            [[ $t =~ ^[0-9]+$ ]] || continue
            threads=$((threads + 1))
            renice -n 0 -p "$t" >/dev/null 2>&1 && raised=$((raised + 1))
            ionice -c 2 -n 7 -p "$t" >/dev/null 2>&1
        done
    done
    log "the SocketCAN guest's job: $raised of its $threads threads at nice 0 beside the host's remaining phases"
fi

"$make" --no-print-directory test-host-workers || note $?
log "host tests without deadlines: exit status so far $rc"

"$make" --no-print-directory test-host-shared || note $?
log "host real-time tests without timing figures: exit status so far $rc"

wait "$guest"; guest_rc=$?
vcan_rc=
if [[ $guest_rc == "$SETUP_FAILED" ]]; then
    log "ERROR: the SocketCAN guest could not be set up; its log's end:"
    tail -n 15 "$logs/guest-setup.log" >&2
    note 1
elif [[ $beside == 1 ]]; then
    vcan_rc=$guest_rc
    log "vcan suite ended, exit status $vcan_rc; its log:"
    cat "$logs/vcan.log"
else
    AMRD_VCAN_PREPARED=$prep "$make" --no-print-directory test-vcan; vcan_rc=$?
fi
[[ -z $vcan_rc ]] || { [[ $vcan_rc -eq 0 ]] || note "$vcan_rc"; log "vcan suite exit status $vcan_rc"; }
log "make test exit status $rc"
exit "$rc"
