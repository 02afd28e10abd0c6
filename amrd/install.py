"""`amrd install-service`: put the daemon in service on the robot computer in one step.

    amrd install-service [--dry-run] [--prefix DIR] [--build NAME]

What it installs (paths under --prefix, default /):
  etc/systemd/system/amrd.service      the unit, ExecStart pointing at the amrd of THIS installation
  etc/systemd/network/80-can0.network  can0 at 1 Mbit/s with restart after bus-off (systemd-networkd)
  etc/amrd/<build>.yaml                the example build (the unit's AMRD_BUILD names it)
  etc/amrd/zenoh-robot.json5           the robot's zenoh configuration (authentication + access control)
  etc/amrd/zenoh-users.txt             the zenoh user:password file, empty (0640)
  usr/share/doc/amrd/service.md        the document the unit's Documentation= names
and, as root without --prefix, the system user `amrd`.

A file that exists with other content is never overwritten: it is kept and the shipped version is
written beside it as `<file>.dist` (the edited one is the operator's). `--dry-run` writes nothing and
prints the plan. The plan is a pure function (`plan`), the shell (`apply`) only writes and reports.
"""
from __future__ import annotations

import os
import pwd
import shutil
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

from .atomicfile import write_atomic

SOURCE_DIRS = ("data/service",)  # inside the amrd package (a wheel); a checkout's systemd/ otherwise


class InstallError(Exception):
    pass


@dataclass(frozen=True)
class Item:
    """One file to install: `dest` relative to the prefix, its content, mode and group ('amrd' or None)."""

    dest: str
    content: bytes
    mode: int
    group: str | None = None


def service_files() -> Path:
    """Where the shipped service files are: the package's data (wheel) or the checkout's systemd/ folder."""
    pkg = Path(__file__).resolve().parent
    for d in SOURCE_DIRS:
        if (pkg / d / "amrd.service").is_file():
            return pkg / d
    src = pkg.parent / "systemd"
    if (src / "amrd.service").is_file():
        return src
    raise InstallError("the service files are not in this installation (neither amrd/data/service nor a "
                       "checkout's systemd/): install from the repository or a wheel built from it")


def _doc_file(src: Path) -> Path | None:
    for p in (src / "service.md", src.parent / "docs" / "service.md"):
        if p.is_file():
            return p
    return None


def build_file(src: Path, build: str) -> bytes:
    """The example build for the service: the shipped example (paper-n8 on can0) as it is, or for another
    shipped build its geometry and control with the example's service sections (can, zenoh, realtime)."""
    example = (src / "amrd.yaml").read_bytes()
    if build == "paper-n8":
        return example
    import yaml

    from .config import load_build

    doc = dict(load_build(build).raw)
    service = yaml.safe_load(example)
    for sec in ("can", "zenoh", "realtime"):
        if sec in service:
            doc[sec] = service[sec]
    head = (f"# Robot build for the service: /etc/amrd/{build}.yaml (AMRD_BUILD in amrd.service), the shipped\n"
            f"# build {build!r} with the service's can0 / zenoh / real-time sections. Check: amrd check-config FILE\n")
    return (head + yaml.safe_dump(doc, sort_keys=False)).encode()


def plan(src: Path, amrd_exe: str, build: str = "paper-n8") -> list[Item]:
    """The files to install for `build`, the unit's ExecStart pointing at `amrd_exe`."""
    unit = (src / "amrd.service").read_text()
    unit = unit.replace("/opt/amrd/venv/bin/amrd", amrd_exe)
    unit = unit.replace("Environment=AMRD_BUILD=paper-n8", f"Environment=AMRD_BUILD={build}")
    items = [
        Item("etc/systemd/system/amrd.service", unit.encode(), 0o644),
        Item("etc/systemd/network/80-can0.network", (src / "80-can0.network").read_bytes(), 0o644),
        Item(f"etc/amrd/{build}.yaml", build_file(src, build), 0o640, "amrd"),
        Item("etc/amrd/zenoh-robot.json5", (src / "zenoh-robot.json5").read_bytes(), 0o640, "amrd"),
        Item("etc/amrd/zenoh-users.txt", b"", 0o640, "amrd"),
    ]
    doc = _doc_file(src)
    if doc is not None:
        items.append(Item("usr/share/doc/amrd/service.md", doc.read_bytes(), 0o644))
    return items


def _outcome(path: Path, content: bytes) -> str:
    """'new' | 'same' | 'kept' (exists with other content: the operator's edit)."""
    if not path.exists():
        return "new"
    return "same" if path.read_bytes() == content else "kept"


def apply(items: list[Item], prefix: Path, dry_run: bool, out=sys.stdout) -> dict:
    """Write the items under `prefix`; returns {dest: outcome}. Ownership (root:amrd) only for prefix '/'."""
    system = prefix == Path("/")
    gid = None
    if system and not dry_run:
        try:
            gid = pwd.getpwnam("amrd").pw_gid
        except KeyError:
            gid = None
    done = {}
    for it in items:
        path = prefix / it.dest
        what = _outcome(path, it.content)
        if what == "kept":
            dist = path.with_name(path.name + ".dist")
            line = f"kept   {path} (edited; the shipped version {'would go' if dry_run else 'is'} in {dist.name})"
            if not dry_run:
                _write(dist, it.content, it.mode, gid if it.group else None)
        elif what == "same":
            line = f"same   {path}"
        else:
            line = f"{'would write' if dry_run else 'wrote'}  {path}"
            if not dry_run:
                _write(path, it.content, it.mode, gid if it.group else None)
        done[it.dest] = what
        print(line, file=out)
    return done


def _write(path: Path, content: bytes, mode: int, gid: int | None) -> None:
    write_atomic(path, content, mode, gid)


def ensure_user(dry_run: bool, out=sys.stdout) -> None:
    try:
        pwd.getpwnam("amrd")
        print("user   amrd exists", file=out)
        return
    except KeyError:
        pass
    cmd = ["useradd", "--system", "--home-dir", "/var/lib/amrd", "--no-create-home", "--shell", "/usr/sbin/nologin",
           "--user-group", "amrd"]
    if dry_run:
        print("would run  " + " ".join(cmd), file=out)
        return
    exe = shutil.which("useradd")
    if exe is None:
        raise InstallError("useradd not found: create the system user 'amrd' by hand, then run this again")
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=30)
    if r.returncode != 0:
        raise InstallError(f"useradd amrd failed: {r.stderr.strip().splitlines()[-1] if r.stderr.strip() else r.returncode}")
    print("user   amrd created", file=out)


def next_steps(prefix: Path, build: str) -> str:
    etc = prefix / "etc/amrd"
    return "\n".join([
        "next:",
        f"  1. edit {etc}/{build}.yaml: node ids, geometry, limits of THIS robot; check it with "
        f"`amrd check-config {etc}/{build}.yaml`",
        f"  2. add zenoh users (user:password lines) to {etc}/zenoh-users.txt and review the roles in "
        f"{etc}/zenoh-robot.json5 (docs/zenoh-security.md)",
        "  3. systemctl daemon-reload && systemctl enable --now systemd-networkd amrd",
        "  4. journalctl -u amrd -f; then commission the segments before the first start",
    ])


def install_command(args) -> int:
    prefix = Path(args.prefix or "/")
    try:
        if not prefix.is_absolute():
            prefix = prefix.resolve()
        if prefix == Path("/") and not args.dry_run and os.geteuid() != 0:
            print("amrd install-service: needs root to install into / (or use --prefix DIR / --dry-run)", file=sys.stderr)
            return 2
        from .config import ConfigError, load_build

        try:
            load_build(args.build)
        except ConfigError as e:
            print(f"amrd install-service: --build {args.build!r} is not a valid build: {e}".splitlines()[0], file=sys.stderr)
            return 2
        exe = str(Path(sys.argv[0]).resolve()) if Path(sys.argv[0]).name == "amrd" else shutil.which("amrd")
        exe = exe or str(Path(sys.executable).parent / "amrd")
        items = plan(service_files(), exe, args.build)
        print(f"amrd install-service: {'plan (nothing written)' if args.dry_run else 'installing'} under {prefix}"
              f", ExecStart={exe}")
        if prefix == Path("/"):
            ensure_user(args.dry_run)
        else:
            print("user   (not created under --prefix)")
        apply(items, prefix, args.dry_run)
        print(next_steps(prefix, args.build))
    except BrokenPipeError:  # stdout closed by its reader: quiet_pipe ends the process
        raise
    except (InstallError, OSError) as e:
        msg = f"{e.strerror}: {e.filename}" if isinstance(e, OSError) and e.filename else str(e)
        print(f"amrd install-service: {msg}", file=sys.stderr)
        return 2
    return 0


def add_install_parser(sub) -> None:
    p = sub.add_parser("install-service", help="install the systemd unit, can0 network file and /etc/amrd",
                       description=__doc__.split("\n\n")[0])
    p.add_argument("--dry-run", action="store_true", help="print what would be written; write nothing")
    p.add_argument("--prefix", metavar="DIR", help="install under DIR instead of / (no user, no ownership)")
    p.add_argument("--build", default="paper-n8", metavar="NAME", help="the build the unit runs (default paper-n8)")
    p.set_defaults(func=install_command)
