#!/usr/bin/env bash
# `make test` on any machine, fresh or not: the host suite, then the SocketCAN (vcan) suite.
#
#   scripts/make-test.sh          (run by `make test`, after `make venv`)
#
# 1. the host's tools (scripts/vcan/setup-host.sh host: cyclictest, systemd-analyze; seconds);
# 2. the guest's packages (setup-host.sh guest: qemu, Debian's kernel, virtme-ng) are installed in the
#    background, logged to $AMRD_TEST_LOGS/guest-setup.log: on a fresh machine they are the slowest install,
#    and only the guest uses them, so they cost no time while the host suite runs;
# 3. the host suite (make test-host: its two phases);
# 4. when the guest's set-up has finished, the vcan suite (make test-vcan).
# Exit status: 0 only if both suites passed (and the guest could be set up). Every child is waited for.
#
# Environment: AMRD_VENV (default <repo>/.venv), AMRD_TEST_LOGS (default <repo>/out/test), MAKE, and
# what setup-host.sh and the make targets read (PYTEST_ARGS, AMRD_SKIP_APT, ...).
set -uo pipefail

script_dir=$(cd -- "$(dirname -- "${BASH_SOURCE[0]}")" && pwd -P)
repo=$(cd -- "$script_dir/.." && pwd -P)
venv=${AMRD_VENV:-$repo/.venv}
logs=${AMRD_TEST_LOGS:-$repo/out/test}
make=${MAKE:-make}
cd "$repo"
mkdir -p "$logs"
log() { printf '[make-test] %s (+%ds)\n' "$*" "$SECONDS" >&2; }

AMRD_VENV=$venv scripts/vcan/setup-host.sh host || { log "ERROR: the host's tools could not be installed"; exit 1; }

log "setting up the SocketCAN guest in the background (log: ${logs#"$repo"/}/guest-setup.log)"
AMRD_VENV=$venv nice -n 5 scripts/vcan/setup-host.sh guest >"$logs/guest-setup.log" 2>&1 </dev/null &
guest_setup=$!
trap 'kill "$guest_setup" 2>/dev/null' INT TERM

rc=0
"$make" --no-print-directory test-host || rc=$?
log "host suite exit status $rc"

if wait "$guest_setup"; then
    log "guest set-up done"
    "$make" --no-print-directory test-vcan || { r=$?; log "vcan suite exit status $r"; [[ $rc -ne 0 ]] || rc=$r; }
else
    log "ERROR: the SocketCAN guest could not be set up; its log's end:"
    tail -n 15 "$logs/guest-setup.log" >&2
    rc=1
fi
exit "$rc"
