#!/usr/bin/env bash
# Run the vcan pytest suite inside a virtme-ng guest booted from Debian's stock
# kernel (linux-image-amd64), which has SocketCAN + vcan, on a host kernel that
# has neither.
#
#   scripts/vcan/run-in-guest.sh [PYTEST_ARGS...]
#
# Inside the guest: lo up, `modprobe vcan`, vcan0 and vcan1 created and up, numba's cache of the control
# kernel (compiled on the host for a generic CPU) in the shared dir, then
#   <repo>/.venv/bin/python -m pytest -m vcan [PYTEST_ARGS...]
# from the repository root.  The guest sees the host's filesystem read-only
# (9p); only a fresh mktemp directory is shared read-write, and pytest's exit
# status is written there and read back, so it does not depend on vng
# forwarding it.  Exit status: pytest's, or
#   124  the guest did not finish within AMRD_VCAN_TIMEOUT seconds
#   125  the guest never reported a status (boot/vng failure; see log above)
#   126  a prerequisite is missing on the host (kernel image, vng, venv)
#   127  vcan could not be set up inside the guest (modprobe/ip failed)
#
# Environment (all optional):
#   AMRD_VCAN_KERNEL   path of the kernel image (default: newest /boot/vmlinuz-*-amd64
#                      that has a matching /lib/modules directory)
#   AMRD_VCAN_TIMEOUT  overall bound in seconds for boot + tests (default 900)
#   AMRD_VCAN_MEMORY   guest memory (default 1G)
#   AMRD_VCAN_CPUS     guest vCPUs (default: host CPU count, max 4)
#   AMRD_VCAN_RT       the two real-time tests: auto (default) runs them under KVM only (under software
#                      emulation they fail every time after a minute or more each: they are skipped, with
#                      the reason); 1 runs them either way (emulated: the paper scenario at AMRD_VCAN_RT_HZ,
#                      default 10 Hz, everything scaled alike); 0 leaves them out
#   AMRD_VENV          virtualenv used on the host (vng) and in the guest (pytest)
#                      (default <repo>/.venv)
#   AMRD_VCAN_GUEST_KERNEL  AMRD_KERNEL in the guest (default: auto under KVM, numpy under software
#                      emulation, see the guest script below)
#   AMRD_VCAN_NUMBA_CACHE  the control kernel's numba cache compiled beforehand for the guest
#                      (run-in-guest.sh --compile-kernel DIR compiles it, without booting anything)
#   VNG                vng executable (default <venv>/bin/vng, else vng on PATH)
#   AMRD_VCAN_KVM      auto (default): KVM if the boot probe below answers, else software emulation;
#                      0: software emulation without probing; 1: KVM without probing
#   AMRD_VCAN_KVM_PROBE_S  the probe's bound in seconds (default 10)
#
# KVM: on some build machines (nested virtualisation) a KVM guest hangs in the kernel's first instructions
# (no console line, ever) although /dev/kvm answers.  So before booting the guest, the stock kernel is booted
# once under KVM with no root file system, while the control kernel compiles: if it reaches its "VFS: Unable
# to mount root" panic (the whole kernel initialised; ~11 s under software emulation on a loaded 2-core
# host) within AMRD_VCAN_KVM_PROBE_S, the guest runs under KVM (AMRD_VCAN_EMULATED=0: the real-time tests
# run the paper scenario at its own rate); otherwise (logged) it runs under software emulation
# (--disable-kvm: boot ~20-30 s, Python ~100x slower; AMRD_VCAN_EMULATED=1, see AMRD_VCAN_RT).
# On the 2-core build VM this was written on (nested KVM), the probe's kernel printed nothing in 60 s.
set -euo pipefail


script_dir=$(cd -- "$(dirname -- "${BASH_SOURCE[0]}")" && pwd -P)
repo=$(cd -- "$script_dir/../.." && pwd -P)
venv=${AMRD_VENV:-$repo/.venv}

# The control step (amrd/control/kernel.py, numba) and the HIL plant's kernels (hil/world/*_kernel.py) compiled for
# a generic x86-64 CPU into numba cache DIR.
compile_kernel() {
    NUMBA_CACHE_DIR="$1" NUMBA_CPU_NAME=generic "$venv/bin/python" -c \
        "import amrd.control.kernel, hil.world.geometry_kernel, hil.world.body_kernel"
}
if [[ ${1:-} == --compile-kernel ]]; then
    [[ -n ${2:-} ]] || { echo "usage: run-in-guest.sh --compile-kernel DIR" >&2; exit 2; }
    mkdir -p -- "$2" && compile_kernel "$2"; exit
fi
timeout_s=${AMRD_VCAN_TIMEOUT:-900}
memory=${AMRD_VCAN_MEMORY:-1G}
cpus=${AMRD_VCAN_CPUS:-$(n=$(nproc 2>/dev/null || echo 2); echo $((n > 4 ? 4 : n)))}

log() { printf '[vcan-guest] %s\n' "$*" >&2; }
die() { log "ERROR: $2"; exit "$1"; }

# --- kernel ------------------------------------------------------------------
kernel=${AMRD_VCAN_KERNEL:-}
if [[ -z $kernel ]]; then
    while IFS= read -r k; do
        ver=${k#/boot/vmlinuz-}
        if [[ -d /lib/modules/$ver/kernel ]]; then kernel=$k; fi
    done < <(ls -1 /boot/vmlinuz-*-amd64 2>/dev/null | sort -V)
fi
[[ -n $kernel && -r $kernel ]] ||
    die 126 "no readable /boot/vmlinuz-*-amd64 with modules (install linux-image-amd64: scripts/vcan/setup-host.sh)"
kver=${kernel##*/vmlinuz-}
[[ -f /lib/modules/$kver/modules.dep ]] ||
    log "warning: /lib/modules/$kver/modules.dep missing; modprobe in the guest may fail"

# --- tools -------------------------------------------------------------------
[[ -x $venv/bin/python ]] || die 126 "no virtualenv at $venv (python3 -m venv .venv && .venv/bin/pip install -e '.[test]')"
vng=${VNG:-}
if [[ -z $vng ]]; then
    if [[ -x $venv/bin/vng ]]; then vng=$venv/bin/vng
    else vng=$(command -v vng || true); fi
fi
[[ -n $vng && -x $vng ]] || die 126 "vng not found (scripts/vcan/setup-host.sh installs virtme-ng into $venv)"
command -v qemu-system-x86_64 >/dev/null || die 126 "qemu-system-x86_64 not found (apt-get install qemu-system-x86)"
# vng runs its helpers (virtme-run, ...) through PATH; they live next to it.
export PATH="$(dirname -- "$vng"):$PATH"

# --- shared work dir -----------------------------------------------------------
work=$(mktemp -d "${TMPDIR:-/tmp}/amrd-vcan.XXXXXXXX")
chmod 755 "$work"
probe_pid=
cleanup() { [[ -z $probe_pid ]] || kill -9 "$probe_pid" 2>/dev/null; rm -rf -- "$work"; }
trap cleanup EXIT
mkdir -p "$work/home" "$work/numba"

# --- KVM or software emulation ---------------------------------------------------
# The probe: the kernel, booted under KVM without a root file system, reaches its mount-root panic within
# the bound (polled every 0.2 s; qemu killed at the bound).  It runs while the control kernel compiles below.
probe_log=$work/kvm-probe.log
probe_bound=${AMRD_VCAN_KVM_PROBE_S:-10}
kvm_probe_start() {
    [[ -r /dev/kvm && -w /dev/kvm ]] || { log "no usable /dev/kvm"; return 1; }
    qemu-system-x86_64 -accel kvm -cpu host -m 256 -smp 1 -display none -nodefaults -no-reboot \
        -serial "file:$probe_log" -kernel "$kernel" -append "console=ttyS0 panic=-1 loglevel=4" \
        </dev/null >/dev/null 2>&1 &
    probe_pid=$!
    probe_t0=$SECONDS
}
kvm_probe_answered() {
    [[ -n $probe_pid ]] || return 1
    local ok=1
    while ((SECONDS - probe_t0 < probe_bound)); do
        if grep -qa 'Unable to mount root' "$probe_log" 2>/dev/null; then ok=0; break; fi
        kill -0 "$probe_pid" 2>/dev/null || break
        sleep 0.2
    done
    grep -qa 'Unable to mount root' "$probe_log" 2>/dev/null && ok=0
    kill -9 "$probe_pid" 2>/dev/null; wait "$probe_pid" 2>/dev/null; probe_pid=
    if [[ $ok == 0 ]]; then
        log "KVM boot probe answered within $((SECONDS - probe_t0)) s: the guest runs under KVM"
    else
        log "KVM boot probe: the kernel did not reach its mount-root panic within ${probe_bound} s (console's last line: $(tr -dc '[:print:]\n' <"$probe_log" 2>/dev/null | tail -n1 | cut -c1-100)); falling back to software emulation (--disable-kvm)"
    fi
    return "$ok"
}
kvm_mode=${AMRD_VCAN_KVM:-auto}
case $kvm_mode in
    0) log "software emulation (AMRD_VCAN_KVM=0)" ;;
    1) log "KVM (AMRD_VCAN_KVM=1, not probed)" ;;
    *) kvm_probe_start || true ;;
esac

# The compiled control step (amrd/control/kernel.py, numba): compiling it under software emulation
# would take minutes per process, and numba's cache is keyed by the CPU model, which differs in the
# guest.  So compile it here once for a generic x86-64 CPU into the shared directory; the guest, with
# the same NUMBA_CPU_NAME, only loads it.
# AMRD_VCAN_NUMBA_CACHE: a cache compiled beforehand (`--compile-kernel DIR`, which make test runs while the
# guest's packages install): copied in, and the import below only loads it.
if [[ -n ${AMRD_VCAN_NUMBA_CACHE:-} && -d $AMRD_VCAN_NUMBA_CACHE ]]; then
    cp -a -- "$AMRD_VCAN_NUMBA_CACHE/." "$work/numba/"
    log "the control kernel for the guest: compiled beforehand ($AMRD_VCAN_NUMBA_CACHE), loaded to check it"
else
    log "compiling the control kernel for the guest (generic x86-64, numba cache in the shared dir)"
fi
compile_kernel "$work/numba" || die 126 "could not compile amrd.control.kernel on the host"
case $kvm_mode in
    0) kvm=0 ;;
    1) kvm=1 ;;
    *) if kvm_probe_answered; then kvm=1; else kvm=0; fi ;;
esac

# The guest script.  Arguments are embedded with printf %q (bash on both sides:
# the guest runs this machine's own /bin/bash).
{
    printf '#!/bin/bash\n'
    printf 'work=%q\nrepo=%q\nvenv=%q\n' "$work" "$repo" "$venv"
    # opt-in knobs of the suite, passed through to the guest
    printf 'export AMRD_VCAN_RT=%q AMRD_VCAN_RT_SECONDS=%q AMRD_VCAN_RT_HZ=%q\n' "${AMRD_VCAN_RT:-auto}" \
        "${AMRD_VCAN_RT_SECONDS:-20}" "${AMRD_VCAN_RT_HZ:-10}"
    # software-emulated (--disable-kvm below): the real-time tests scale their rate; under KVM they run at it
    printf 'export AMRD_VCAN_EMULATED=%q\n' "$((1 - kvm))"
    # The control step's implementation in the guest's processes (AMRD_KERNEL, amrd/control/step.py). Under
    # software emulation loading numba and the compiled kernel is ~1.1 s of CPU per process on the host,
    # ~100x that in the guest (the daemon process took 70-130 s to start); the vcan suite tests the CAN path
    # through the kernel's SocketCAN, not the step, so there it runs the numpy reference of the same equations
    # (the compiled kernel is tested against it on the host: tests/unit/amrd/test_kernel.py). Under KVM: the
    # compiled kernel, as on the robot.
    printf 'export AMRD_KERNEL=%q\n' "${AMRD_VCAN_GUEST_KERNEL:-$([[ $kvm == 1 ]] && echo auto || echo numpy)}"
    printf 'pytest_args=('
    for a in "$@"; do printf ' %q' "$a"; done
    printf ' )\n'
    cat <<'GUEST'
set -u
up() { cut -d' ' -f1 /proc/uptime; }
echo "[guest] kernel $(uname -r), userspace up at $(up) s (guest clock), control step AMRD_KERNEL=$AMRD_KERNEL"
report() { echo "$1" > "$work/rc"; sync; exit "$1"; }
ip link set lo up 2>/dev/null || true
# vcan0, and vcan1 for the robot on two buses (can.buses)
if ! { modprobe vcan && ip link add dev vcan0 type vcan && ip link set up vcan0 \
        && ip link add dev vcan1 type vcan && ip link set up vcan1; }; then
    echo "[guest] ERROR: could not create vcan0 / vcan1" >&2
    report 127
fi
ip -details link show vcan0 | sed 's/^/[guest] /'
ip -details link show vcan1 | sed 's/^/[guest] /'
cd "$repo" || report 127
export PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1 HOME=/root
export TMPDIR=/tmp
export NUMBA_CACHE_DIR="$work/numba" NUMBA_CPU_NAME=generic
t0=$(up)
"$venv/bin/python" -m pytest -p no:cacheprovider -m vcan "${pytest_args[@]}"
rc=$?
echo "[guest] pytest exit $rc after $(awk -v a="$t0" -v b="$(up)" 'BEGIN { printf "%.1f", b - a }') s (guest uptime $(up) s)"
report "$rc"
GUEST
} >"$work/guest.sh"
chmod 755 "$work/guest.sh"

accel=(--disable-kvm)
[[ $kvm == 0 ]] || accel=()
log "kernel $kernel, vng $vng ($("$vng" --version 2>/dev/null | head -n1)), $([[ $kvm == 1 ]] && echo KVM || echo "software emulation"), timeout ${timeout_s}s"
start=$(date +%s.%N)
set +e
# HOME is pointed at the work dir so vng neither reads a user's
# ~/.config/virtme-ng nor needs a writable home.  No network (-net none is
# vng's default without --network): the guest's loopback is its own.
# Output goes through a pipe: qemu reopens /proc/self/fd/1 and /proc/self/fd/2
# with O_TRUNC, which would truncate (and overwrite) a CI log file that stdout
# or stderr is redirected to.  Guest stdout and stderr are merged.
HOME="$work/home" timeout --kill-after=30 "$timeout_s" \
    "$vng" "${accel[@]}" \
    --run "$kernel" \
    --user root \
    --name amrd-vcan \
    --memory "$memory" --cpus "$cpus" \
    --cwd "$repo" \
    --rwdir "$work" \
    --exec "$work/guest.sh" \
    </dev/null 2>&1 | cat
vng_rc=${PIPESTATUS[0]}
set -e
elapsed=$(awk -v a="$start" -v b="$(date +%s.%N)" 'BEGIN { printf "%.1f", b - a }')

if [[ -s $work/rc ]]; then
    rc=$(tr -dc '0-9' <"$work/rc")
    rc=${rc:-125}
    log "guest pytest exit status $rc (vng exit $vng_rc), wall time ${elapsed}s"
    exit "$rc"
fi
if [[ $vng_rc -eq 124 || $vng_rc -eq 137 ]]; then
    die 124 "guest did not finish within ${timeout_s}s (wall ${elapsed}s)"
fi
die 125 "guest reported no status (vng exit $vng_rc, wall ${elapsed}s): boot or vng failure"
