"""What `amrd install-service` writes for a build, as pure functions of the build and the shipped files.

  network_file(channel, can)     systemd-networkd's .network for one CAN bus of the build: classic
                                 (BitRate) or CAN FD (BitRate + DataBitRate, FDMode=yes)
  bind_unit(unit, channels)      the unit bound to (BindsTo=, After=) the devices of the build's buses
  sandbox_problem(unit, paths)   an ExecStart the unit's sandbox would hide (PrivateTmp, ProtectHome)
  credentials(template)          the zenoh configuration with a fresh random password for the daemon's
                                 user, and the users dictionary holding it
  service_build(spec)            the build file to install as /etc/amrd/NAME.yaml: a file given by path
                                 as it is (the user's own can / zenoh / realtime sections kept), a shipped
                                 name with the service example's sections
"""
from __future__ import annotations

import os
import re
import secrets
from pathlib import Path, PurePosixPath

NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")
PASSWORD_PLACEHOLDER = "@AMRD_ZENOH_PASSWORD@"
DAEMON_USER = "amrd"

# directories a systemd sandbox setting makes invisible (or empty) to the service's processes
HIDDEN_BY = (
    ("PrivateTmp", ("/tmp", "/var/tmp")),
    ("ProtectHome", ("/home", "/root", "/run/user")),
)


def bus_channels(can) -> list[str]:
    """The CAN channels of a build's `can` section (a Build's typed view): every can.buses channel, else
    can.channel; [] when the interface is not SocketCAN (no network device to bring up)."""
    if can.interface != "socketcan":
        return []
    if can.buses:
        return [b["channel"] for b in can.buses]  # a list of {channel, nodes} maps
    return [can.channel]


def _rate(bps: int) -> str:
    return f"{bps // 1_000_000}M" if bps % 1_000_000 == 0 else (f"{bps // 1000}K" if bps % 1000 == 0 else str(bps))


def network_file(channel: str, can, build_name: str) -> str:
    """The systemd-networkd file bringing `channel` up at the build's bit rates, restarted after bus-off."""
    if can.fd:
        what = f"CAN FD, {_rate(can.bitrate)}bit/s arbitration, {_rate(can.data_bitrate)}bit/s data (can.fd)"
        rates = [f"BitRate={_rate(can.bitrate)}", f"DataBitRate={_rate(can.data_bitrate)}", "FDMode=yes"]
    else:
        what = f"classic CAN at {_rate(can.bitrate)}bit/s"
        rates = [f"BitRate={_rate(can.bitrate)}", "TripleSampling=no"]
    return "\n".join([
        f"# systemd-networkd: {channel} for the amrd build {build_name}: {what},",
        "# with automatic restart after bus-off. Written by `amrd install-service` from the build's can section.",
        "[Match]",
        f"Name={channel}",
        "",
        "[CAN]",
        *rates,
        "RestartSec=100ms",
        "BusErrorReporting=yes",
        "",
    ])


def device_unit(channel: str) -> str:
    return f"sys-subsystem-net-devices-{channel}.device"


def bind_unit(unit: str, channels: list[str]) -> str:
    """The unit with its After= and BindsTo= naming the devices of `channels` (none: bound to no device)."""
    devices = " ".join(device_unit(c) for c in channels)
    out = []
    for line in unit.splitlines():
        if line.startswith("After="):
            line = "After=network.target" + (f" {devices}" if devices else "")
        elif line.startswith("BindsTo="):
            if not devices:
                continue
            line = f"BindsTo={devices}"
        out.append(line)
    return "\n".join(out) + "\n"


def _setting(unit: str, key: str) -> bool:
    """A boolean [Service] setting of the unit text (the last one wins, as in systemd)."""
    value = None
    for line in unit.splitlines():
        k, sep, v = line.partition("=")
        if sep and k.strip() == key:
            value = v.strip().lower()
    return value in ("yes", "true", "on", "1", "read-only", "tmpfs")


def sandbox_problem(unit: str, paths: dict[str, str]) -> str | None:
    """The first of `paths` ({what: absolute path}, e.g. the ExecStart program, its interpreter, the package)
    that the unit's sandbox hides from the service, as one line naming the setting; None when all are visible."""
    for what, path in paths.items():
        p = PurePosixPath(path)
        for setting, dirs in HIDDEN_BY:
            for d in dirs:
                if (p == PurePosixPath(d) or PurePosixPath(d) in p.parents) and _setting(unit, setting):
                    return (f"{what} {path} is under {d}, which the unit hides from the service ({setting}=yes): "
                            f"install amrd where the service sees it (e.g. a venv in /opt/amrd) and run this again")
    return None


def interpreter_of(exe: str) -> str | None:
    """The interpreter of a console script (its #! line), or None."""
    try:
        with open(exe, "rb") as f:
            first = f.readline(4096)
    except OSError:
        return None
    if not first.startswith(b"#!"):
        return None
    parts = first[2:].decode("utf-8", "replace").split()
    return parts[0] if parts else None


def interpreter_note(interp: str | None, own: dict | None = None) -> str:
    """What the install should tell of the unit's interpreter: the note of amrd.runtime.interpreter (a shared
    libpython runs the tick slower) when that interpreter is this process's (`own`: its report; None: read
    it), else "" (another interpreter is not inspected)."""
    if not interp:
        return ""
    from amrd.runtime import interpreter

    own = own if own is not None else interpreter.report()
    try:
        same = os.path.realpath(interp) == os.path.realpath(own["executable"])
    except (OSError, ValueError):
        return ""
    return own["note"] if same else ""


def credentials(template: str, password: str | None = None) -> tuple[str, str]:
    """(zenoh configuration, users dictionary) with a fresh random password for the daemon's user (or `password`)."""
    pw = password or secrets.token_urlsafe(24)
    if PASSWORD_PLACEHOLDER not in template:
        raise ValueError(f"the shipped zenoh configuration has no {PASSWORD_PLACEHOLDER} to fill")
    return template.replace(PASSWORD_PLACEHOLDER, pw), f"{DAEMON_USER}:{pw}\n"


def build_name(spec: str) -> str:
    """NAME of /etc/amrd/NAME.yaml: a shipped build's name, or a file's stem."""
    p = Path(spec)
    return p.stem if is_path(spec) else spec


def is_path(spec: str) -> bool:
    p = Path(spec)
    return "/" in spec or p.suffix in (".yaml", ".yml") or p.exists()
