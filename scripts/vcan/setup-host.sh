#!/usr/bin/env bash
# Idempotent host setup for the test suite: the host's tools, and the SocketCAN guest's packages.
#
#   scripts/vcan/setup-host.sh [all|host|guest]      (default: all)
#
# host   Debian packages the host suite uses (--no-install-recommends), installed only if missing:
#          rt-tests systemd   cyclictest, systemd-analyze
#          make               the README's entry point (make test)
#        plus python3-venv if the distribution's python3 (scripts/base-python) has no venv / ensurepip.
# guest  what the vcan suite's virtme-ng guest needs:
#          qemu-system-x86    the VM (KVM if run-in-guest.sh's boot probe answers, else software emulation)
#          linux-image-amd64  Debian's stock kernel + modules: has SocketCAN and vcan
#          busybox-static     virtme-ng needs it to build the guest's initramfs
#                             (the stock kernel has 9p/virtio as modules)
#          kmod iproute2      modprobe / ip inside the guest (the guest runs the host's binaries)
#          can-utils          candump/cansend for debugging
#        and virtme-ng (vng) in the project virtualenv (<repo>/.venv, created if absent). It lives
#        there rather than system-wide because the guest boots virtme-ng's own init from its install
#        directory, which the guest sees over the shared filesystem; run-in-guest.sh puts <venv>/bin
#        on PATH for vng's helper commands.
# guest-fetch  only downloads the guest's missing packages into apt's cache (apt-get update + install
#        --download-only: network, hardly any CPU); a later `guest` installs them without updating again.
# `make test` runs `host` first, `guest-fetch` in the background while the host's timing tests run, then
# `guest` in the background while the rest of the host suite runs (the guest's packages are the slow install
# of a fresh machine, and only the guest uses them).
#
# Environment: AMRD_VENV (default <repo>/.venv), AMRD_VIRTME_NG (pip
# requirement, default the version this was verified with), AMRD_GUEST_INITRD=1 to build Debian's initramfs
# for the guest's kernel even where the machine does not boot from /boot (see below), AMRD_SKIP_APT=1 to
# skip the Debian packages.  apt waits up to 15 min for a concurrent apt/dpkg holding the lock.
set -euo pipefail

script_dir=$(cd -- "$(dirname -- "${BASH_SOURCE[0]}")" && pwd -P)
repo=$(cd -- "$script_dir/../.." && pwd -P)
venv=${AMRD_VENV:-$repo/.venv}
virtme_req=${AMRD_VIRTME_NG:-virtme-ng==1.42}

log() { printf '[setup-host] %s\n' "$*" >&2; }

part=${1:-all}
case $part in
    all) packages=(rt-tests systemd make qemu-system-x86 linux-image-amd64 busybox-static kmod iproute2 can-utils) ;;
    host) packages=(rt-tests systemd make) ;;
    guest|guest-fetch) packages=(qemu-system-x86 linux-image-amd64 busybox-static kmod iproute2 can-utils) ;;
    *) log "ERROR: unknown part '$part' (expected all, host, guest or guest-fetch)"; exit 2 ;;
esac

installed() { [[ $(dpkg-query -W -f='${db:Status-Status}' "$1" 2>/dev/null) == installed ]]; }

if [[ ${AMRD_SKIP_APT:-0} != 1 ]]; then
    missing=()
    for p in "${packages[@]}"; do installed "$p" || missing+=("$p"); done
    # the distribution's python3 (the one scripts/base-python prefers) needs python3-venv for its ensurepip
    base=python3; [[ -x /usr/bin/python3 ]] && base=/usr/bin/python3
    if ! "$base" -c 'import venv, ensurepip' >/dev/null 2>&1; then
        installed python3-venv || missing+=(python3-venv)
    fi
    if ((${#missing[@]})); then
        sudo=()
        if [[ $(id -u) -ne 0 ]]; then
            command -v sudo >/dev/null || { log "ERROR: need root (or sudo) to install: ${missing[*]}"; exit 1; }
            sudo=(sudo -n)
        fi
        log "installing: ${missing[*]}"
        apt_opts=(-o DPkg::Lock::Timeout=900 -o Acquire::Retries=3)
        # The guest boots the kernel image directly with virtme-ng's own initramfs: Debian's initramfs for it
        # (update-initramfs, ~30 s of CPU on this machine, on a fresh machine's critical path) is only needed
        # by a machine that boots that kernel itself. Skipped (INITRD=No, honoured by initramfs-tools' kernel
        # hook) only where the running kernel is not one from /boot (a VM or container given its kernel from
        # outside: nothing here boots the new one); AMRD_GUEST_INITRD=1 builds it anyway.
        initrd=()
        if [[ ! -e /boot/vmlinuz-$(uname -r) && ${AMRD_GUEST_INITRD:-0} != 1 ]]; then
            initrd=(INITRD=No)
            log "the running kernel is not booted from /boot: no Debian initramfs for the guest's kernel"
        fi
        fetched=$repo/out/.apt-fetched  # guest-fetch updated the lists and downloaded these (this boot)
        if [[ $part == guest && -e $fetched && $(cat "$fetched") == "${missing[*]}" ]]; then
            log "package lists updated and packages downloaded by guest-fetch: installing from apt's cache"
        else
            "${sudo[@]}" env DEBIAN_FRONTEND=noninteractive apt-get "${apt_opts[@]}" update -q
        fi
        if [[ $part == guest-fetch ]]; then
            "${sudo[@]}" env DEBIAN_FRONTEND=noninteractive apt-get "${apt_opts[@]}" install -y -q --download-only \
                --no-install-recommends "${missing[@]}" </dev/null
            mkdir -p -- "${fetched%/*}" && echo "${missing[*]}" >"$fetched"
            log "downloaded (not installed): ${missing[*]}"
            exit 0
        fi
        "${sudo[@]}" env DEBIAN_FRONTEND=noninteractive "${initrd[@]}" apt-get "${apt_opts[@]}" install -y -q \
            --no-install-recommends "${missing[@]}" </dev/null
        rm -f -- "$fetched"
    else
        log "Debian packages already installed"
    fi
    [[ $part != guest-fetch ]] || exit 0
    if [[ $part != host ]]; then
        ls /boot/vmlinuz-*-amd64 >/dev/null 2>&1 || { log "ERROR: no /boot/vmlinuz-*-amd64 after install"; exit 1; }
    fi
fi
[[ $part == host || $part == guest-fetch ]] && exit 0

if [[ ! -x $venv/bin/python ]]; then
    log "creating virtualenv $venv"
    python3 -m venv "$venv"
fi
want=${virtme_req#*==}
have=$("$venv/bin/vng" --version 2>/dev/null | awk '{print $NF}' || true)
if [[ $virtme_req == *==* && $have == "$want" ]]; then
    log "virtme-ng $have already in $venv"
else
    log "installing $virtme_req into $venv"
    "$venv/bin/python" -m pip install -q "$virtme_req"
fi
"$venv/bin/vng" --version >&2
