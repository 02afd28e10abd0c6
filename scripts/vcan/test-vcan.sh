#!/usr/bin/env bash
# Run the `-m vcan` pytest suite wherever a real SocketCAN vcan0 can exist.
#
#   scripts/vcan/test-vcan.sh [PYTEST_ARGS...]
#
# - If this host already has vcan0 (`ip link show vcan0` works), pytest runs
#   here directly.
# - Otherwise the suite runs inside a virtme-ng guest (run-in-guest.sh), which
#   boots Debian's stock kernel.
# Before booting, the vcan tests are collected on the host: if none exist yet
# (pytest exit 5) this exits 0 without booting.  Once tests exist, every
# failure -- including "no tests ran" (5) inside the guest -- fails.
set -euo pipefail

script_dir=$(cd -- "$(dirname -- "${BASH_SOURCE[0]}")" && pwd -P)
repo=$(cd -- "$script_dir/../.." && pwd -P)
venv=${AMRD_VENV:-$repo/.venv}
py=$venv/bin/python
cd "$repo"

log() { printf '[test-vcan] %s\n' "$*" >&2; }

set +e
"$py" -m pytest -m vcan --collect-only -q "$@" >/dev/null 2>&1
collect_rc=$?
set -e
case $collect_rc in
    0) ;;
    5)
        log "no vcan tests collected: nothing to run (not booting a guest)"
        exit 0
        ;;
    *)
        log "collecting the vcan tests failed (pytest exit $collect_rc):"
        "$py" -m pytest -m vcan --collect-only -q "$@" || true
        exit "$collect_rc"
        ;;
esac

if ip link show vcan0 >/dev/null 2>&1; then
    log "vcan0 exists on this host: running the vcan suite here"
    exec "$py" -m pytest -m vcan "$@"
fi
log "no vcan0 on this kernel: running the vcan suite in a virtme-ng guest"
exec "$script_dir/run-in-guest.sh" "$@"
