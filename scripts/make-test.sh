#!/usr/bin/env bash
# `make test` on any machine, fresh or not: the host suite and the SocketCAN (vcan) suite.
#
#   scripts/make-test.sh          (run by `make test`, after `make venv`)
#
# 1. the host's tools (scripts/vcan/setup-host.sh host: cyclictest, systemd-analyze; seconds);
# 2. the guest's packages (setup-host.sh guest: qemu, Debian's kernel, virtme-ng) are installed in the
#    background, logged to $AMRD_TEST_LOGS/guest-setup.log: on a fresh machine they are the slowest install,
#    and only the guest uses them;
# 3. the host's tests that keep no deadline, on two workers (make test-host-workers);
# 4. the host's real-time tests that measure timing (rates, latencies, jitter, pitch times), alone
#    (make test-host-realtime): nothing else runs beside them, since even the guest at nice 19 beside them
#    once made the commissioning test measure pitch times 25-37 ms long (false findings);
# 5. the host's real-time tests that measure no timing figure (`realtime_shared`, tests/conftest.py), on two
#    workers (make test-host-shared), with the vcan suite in its guest (make test-vcan) beside them at the
#    lowest CPU priority (nice 19; logged to $AMRD_TEST_LOGS/vcan.log and printed when it ends): those tests
#    mostly wait on the wall clock, and the guest (software emulation: CPU-bound) takes the idle CPU.
#    AMRD_VCAN_BESIDE=0 runs the guest after them instead.
# Exit status: 0 only if both suites passed (and the guest could be set up). Every child is waited for.
#
# Environment: AMRD_VENV (default <repo>/.venv), AMRD_TEST_LOGS (default <repo>/out/test), MAKE,
# AMRD_VCAN_BESIDE (default 1, see 5.), and what setup-host.sh and the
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

log "setting up the SocketCAN guest in the background (log: ${logs#"$repo"/}/guest-setup.log)"
AMRD_VENV=$venv nice -n 5 scripts/vcan/setup-host.sh guest >"$logs/guest-setup.log" 2>&1 </dev/null &
guest_setup=$!
children+=("$guest_setup")

rc=0
note() { [[ $rc -ne 0 ]] || rc=$1; }   # the first failure's status is the exit status

"$make" --no-print-directory test-host-workers || note $?
log "host tests without deadlines: exit status $rc"

guest_ok=1
if ! wait "$guest_setup"; then
    guest_ok=0
    log "ERROR: the SocketCAN guest could not be set up; its log's end:"
    tail -n 15 "$logs/guest-setup.log" >&2
    note 1
fi

"$make" --no-print-directory test-host-realtime || note $?
log "host real-time tests that measure timing: exit status so far $rc"

vcan_rc=
if [[ $guest_ok == 1 && $beside == 1 ]]; then
    log "vcan suite started beside the shared real-time tests (nice 19; log: ${logs#"$repo"/}/vcan.log)"
    nice -n 19 "$make" --no-print-directory test-vcan >"$logs/vcan.log" 2>&1 </dev/null &
    vcan=$!
    children+=("$vcan")
fi

"$make" --no-print-directory test-host-shared || note $?
log "host real-time tests without timing figures: exit status so far $rc"

if [[ $guest_ok == 1 && $beside == 1 ]]; then
    wait "$vcan"; vcan_rc=$?
    log "vcan suite (beside the shared real-time tests) ended, exit status $vcan_rc; its log:"
    cat "$logs/vcan.log"
elif [[ $guest_ok == 1 ]]; then
    "$make" --no-print-directory test-vcan; vcan_rc=$?
fi
[[ -z $vcan_rc ]] || { [[ $vcan_rc -eq 0 ]] || note "$vcan_rc"; log "vcan suite exit status $vcan_rc"; }
log "make test exit status $rc"
exit "$rc"
