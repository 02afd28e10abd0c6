#!/usr/bin/env bash
# `make test` on any machine, fresh or not: the host suite and the SocketCAN (vcan) suite.
#
#   scripts/make-test.sh          (run by `make test`, after `make venv`)
#
# 1. the host's tools (scripts/vcan/setup-host.sh host: cyclictest, systemd-analyze; seconds); the project's
#    bytecode and the control kernel compiled once;
# 2. the host's real-time tests that measure timing (rates, latencies, jitter, pitch times) first, alone (make
#    test-host-realtime): nothing CPU-bound runs beside them (the guest at nice 19 beside them once made the
#    commissioning test measure pitch times 25-37 ms long); only the download of the guest's packages
#    (setup-host.sh guest-fetch: network), logged to $AMRD_TEST_LOGS/guest-setup.log;
# 3. in the background: the guest's packages installed (setup-host.sh guest: qemu, Debian's kernel,
#    virtme-ng) and beside them the host-side work the guest needs (test-vcan.sh --prepare: the vcan tests'
#    listing, the control kernel compiled for the guest; $AMRD_TEST_LOGS/guest-prep.log); then the vcan suite
#    in its guest (make test-vcan) at the lowest CPU priority (nice 19; logged to $AMRD_TEST_LOGS/vcan.log,
#    printed when it ends), beside phases 4 and 5 (the guest is software-emulated here: CPU-bound).
#    Measured with the order before: at nice 19 the guest ended at +670 s, ~200 s after the host; at nice 5 it
#    ended at +675 s and the workers' phase took 95 s longer, so the lowest priority stays;
# 4. the host's tests that keep no deadline, on two workers (make test-host-workers);
# 5. the host's real-time tests that measure no timing figure (`realtime_shared`, tests/conftest.py), on two
#    workers (make test-host-shared): they mostly wait on the wall clock;
# 6. the guest is waited for.
#    Why this order: on a fresh machine the guest's packages take minutes to arrive, and the guest then runs
#    for ~6 min; with the timing tests last (alone, after the guest) they added ~3.5 min to its path. First,
#    they overlap the download instead, and the guest's path runs beside phases 4 and 5.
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
trap 'for p in "${children[@]}"; do kill "$p" 2>/dev/null; done' INT TERM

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

SETUP_FAILED=200   # the background job's status when the guest could not be set up
rc=0
note() { [[ $rc -ne 0 ]] || rc=$1; }   # the first failure's status is the exit status

# Phase 1, alone: the timing tests. Beside them only the download of the guest's packages (network).
log "downloading the SocketCAN guest's packages in the background (log: ${logs#"$repo"/}/guest-setup.log)"
AMRD_VENV=$venv nice -n 5 scripts/vcan/setup-host.sh guest-fetch >"$logs/guest-setup.log" 2>&1 </dev/null &
fetch=$!
children+=("$fetch")

"$make" --no-print-directory test-host-realtime || note $?
log "host real-time tests that measure timing: exit status so far $rc"
wait "$fetch"; fetch_rc=$?

# Phase 2: the guest's packages installed and its host-side work done, then its vcan suite at nice 19, all in
# the background beside phases 3 and 4.
prep=$logs/guest-prep
rm -rf -- "$prep"
if [[ $beside == 1 ]]; then
    log "setting up the SocketCAN guest in the background, then its vcan suite at nice 19 (logs: ${logs#"$repo"/}/guest-setup.log, ${logs#"$repo"/}/vcan.log)"
else
    log "setting up the SocketCAN guest in the background (log: ${logs#"$repo"/}/guest-setup.log)"
fi
(
    [[ $fetch_rc == 0 ]] || exit "$SETUP_FAILED"
    # beside the packages' install: the vcan tests' listing and the guest's control kernel (CPU, ~30 s)
    # shellcheck disable=SC2086  # PYTEST_ARGS is a list of words, as make passes it
    AMRD_VENV=$venv nice -n 5 scripts/vcan/test-vcan.sh --prepare "$prep" -q -rs ${PYTEST_ARGS:-} \
        >"$logs/guest-prep.log" 2>&1 </dev/null &
    prep_pid=$!
    AMRD_VENV=$venv nice -n 5 scripts/vcan/setup-host.sh guest >>"$logs/guest-setup.log" 2>&1 </dev/null
    setup_rc=$?
    wait "$prep_pid"
    [[ $setup_rc == 0 ]] || exit "$SETUP_FAILED"
    [[ $beside == 1 ]] || exit 0
    echo "[make-test] vcan suite started (+${SECONDS}s of make test)" >"$logs/vcan.log"
    AMRD_VCAN_PREPARED=$prep nice -n 19 "$make" --no-print-directory test-vcan >>"$logs/vcan.log" 2>&1 </dev/null
) &
guest=$!
children+=("$guest")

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
    log "vcan suite (beside the host's phases without timing figures) ended, exit status $vcan_rc; its log:"
    cat "$logs/vcan.log"
else
    AMRD_VCAN_PREPARED=$prep "$make" --no-print-directory test-vcan; vcan_rc=$?
fi
[[ -z $vcan_rc ]] || { [[ $vcan_rc -eq 0 ]] || note "$vcan_rc"; log "vcan suite exit status $vcan_rc"; }
log "make test exit status $rc"
exit "$rc"
