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

collected=$(mktemp)
trap 'rm -f -- "$collected"' EXIT
set +e
"$py" -m pytest -p no:cacheprovider -m vcan --collect-only "$@" --verbosity=-1 >"$collected" 2>&1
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
        cat "$collected" >&2
        exit "$collect_rc"
        ;;
esac

# Collecting every test module is slow in the emulated guest (Python ~100x
# slower, and each module imports numpy & co.), so unless the caller named
# paths itself, only the files that hold vcan tests are handed to the guest.
# AMRD_VCAN_ALL_FILES=1 turns this off.
files=()
named_path=0
for a in "$@"; do
    [[ $a != -* && -e ${a%%::*} ]] && named_path=1
done
if [[ ${AMRD_VCAN_ALL_FILES:-0} != 1 && $named_path == 0 ]]; then
    mapfile -t files < <(grep -F '::' "$collected" | sed 's/::.*//' | sort -u)
    log "vcan tests in: ${files[*]:-(none found in the listing; collecting everything)}"
fi
set -- "$@" "${files[@]}"

if ip link show vcan0 >/dev/null 2>&1; then
    log "vcan0 exists on this host: running the vcan suite here"
    "$py" -m pytest -m vcan "$@"; exit
fi
log "no vcan0 on this kernel: running the vcan suite in a virtme-ng guest"
"$script_dir/run-in-guest.sh" "$@"
