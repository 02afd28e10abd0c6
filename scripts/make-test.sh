#!/usr/bin/env bash
# `make test` on any machine, fresh or not: the host suite and the SocketCAN (vcan) suite.
#
#   scripts/make-test.sh          (run by `make test`, after `make venv`)
#
# 1. the host's tools (scripts/vcan/setup-host.sh host: cyclictest, systemd-analyze; seconds);
# 2. the guest's packages (setup-host.sh guest: qemu, Debian's kernel, virtme-ng) are installed in the
#    background, logged to $AMRD_TEST_LOGS/guest-setup.log: on a fresh machine they are the slowest install,
#    and only the guest uses them; as soon as they are in, the vcan suite starts in its guest (make
#    test-vcan) at the lowest CPU priority (nice 19; logged to $AMRD_TEST_LOGS/vcan.log, printed when it
#    ends), beside the host's phases 3 and 4 (the guest is software-emulated here: CPU-bound). Measured: at
#    nice 19 the guest ended at +670 s, ~200 s after phase 4; at nice 5 it ended at +675 s and phase 3 took
#    95 s longer (441 against 345 s), so the lowest priority stays;
# 3. the host's tests that keep no deadline, on two workers (make test-host-workers);
# 4. the host's real-time tests that measure no timing figure (`realtime_shared`, tests/conftest.py), on two
#    workers (make test-host-shared): they mostly wait on the wall clock;
# 5. the guest is waited for; then the host's real-time tests that measure timing (rates, latencies, jitter,
#    pitch times) run alone (make test-host-realtime): nothing runs beside them, since even the guest at
#    nice 19 beside them once made the commissioning test measure pitch times 25-37 ms long (false findings).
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

SETUP_FAILED=200   # the background job's status when the guest could not be set up
if [[ $beside == 1 ]]; then
    log "setting up the SocketCAN guest in the background, then its vcan suite at nice 19 (logs: ${logs#"$repo"/}/guest-setup.log, ${logs#"$repo"/}/vcan.log)"
else
    log "setting up the SocketCAN guest in the background (log: ${logs#"$repo"/}/guest-setup.log)"
fi
(
    AMRD_VENV=$venv nice -n 5 scripts/vcan/setup-host.sh guest >"$logs/guest-setup.log" 2>&1 </dev/null ||
        exit "$SETUP_FAILED"
    [[ $beside == 1 ]] || exit 0
    echo "[make-test] vcan suite started (+${SECONDS}s of make test)" >"$logs/vcan.log"
    nice -n 19 "$make" --no-print-directory test-vcan >>"$logs/vcan.log" 2>&1 </dev/null
) &
guest=$!
children+=("$guest")

rc=0
note() { [[ $rc -ne 0 ]] || rc=$1; }   # the first failure's status is the exit status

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
fi

"$make" --no-print-directory test-host-realtime || note $?
log "host real-time tests that measure timing: exit status so far $rc"

if [[ $guest_rc != "$SETUP_FAILED" && $beside != 1 ]]; then
    "$make" --no-print-directory test-vcan; vcan_rc=$?
fi
[[ -z $vcan_rc ]] || { [[ $vcan_rc -eq 0 ]] || note "$vcan_rc"; log "vcan suite exit status $vcan_rc"; }
log "make test exit status $rc"
exit "$rc"
