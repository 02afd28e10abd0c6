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
#   scripts/vcan/test-vcan.sh --prepare DIR [PYTEST_ARGS...]
# does the host-side work beforehand (the listing, the guest's control kernel) into DIR, boots nothing;
# AMRD_VCAN_PREPARED=DIR then uses it.
set -euo pipefail

script_dir=$(cd -- "$(dirname -- "${BASH_SOURCE[0]}")" && pwd -P)
repo=$(cd -- "$script_dir/../.." && pwd -P)
venv=${AMRD_VENV:-$repo/.venv}
py=$venv/bin/python
cd "$repo"

log() { printf '[test-vcan] %s\n' "$*" >&2; }

collect() {  # the vcan tests' listing into file $1, pytest's exit status into $1.rc
    local rc=0
    "$py" -m pytest -p no:cacheprovider -m vcan --collect-only "${@:2}" --verbosity=-1 >"$1" 2>&1 || rc=$?
    echo "$rc" >"$1.rc"
}

# --prepare DIR: the host-side work that needs neither the guest's packages nor a guest, done beforehand
# (make test runs it while those packages install): the listing, and the control kernel compiled for the guest.
if [[ ${1:-} == --prepare ]]; then
    dir=${2:?usage: test-vcan.sh --prepare DIR [PYTEST_ARGS...]}
    shift 2
    mkdir -p -- "$dir"
    collect "$dir/collected.txt" "$@"
    "$script_dir/run-in-guest.sh" --compile-kernel "$dir/numba" && touch "$dir/numba.ok"
    log "prepared in $dir: the listing (pytest exit $(cat "$dir/collected.txt.rc")) and the guest's control kernel"
    exit 0
fi

collected=$(mktemp)
trap 'rm -f -- "$collected" "$collected.rc"' EXIT
prepared=${AMRD_VCAN_PREPARED:-}
if [[ -n $prepared && -s $prepared/collected.txt.rc ]]; then
    cp -- "$prepared/collected.txt" "$collected"
    cp -- "$prepared/collected.txt.rc" "$collected.rc"
    log "the vcan tests' listing: collected beforehand ($prepared)"
else
    collect "$collected" "$@"
fi
collect_rc=$(cat "$collected.rc")
[[ -n $prepared && -e $prepared/numba.ok ]] && export AMRD_VCAN_NUMBA_CACHE=$prepared/numba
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
