"""`amrd install-service`: put the daemon in service on the robot computer in one step.

    amrd install-service [--dry-run] [--prefix DIR] [--build NAME|FILE] [--exec-start PATH]

What it installs (paths under --prefix, default /), fitted to the build (amrd/cli/install_plan.py):
  etc/systemd/system/amrd.service        the unit, ExecStart pointing at the amrd of THIS installation, bound to
                                         (BindsTo=, After=) the device of every CAN bus of the build
  etc/systemd/network/80-<canX>.network  one per bus of the build (can.channel, or every can.buses channel):
                                         classic (BitRate) or CAN FD (DataBitRate, FDMode=yes), restart after bus-off
  etc/amrd/<NAME>.yaml                   the build: a FILE as it is (its own can, zenoh, realtime sections), NAME
                                         its stem; a shipped NAME with the service example's sections
  etc/amrd/zenoh-robot.json5             the robot's zenoh configuration (authentication + access control), with a
                                         random password for the daemon's user, created once (0600, owner amrd)
  etc/amrd/zenoh-users.txt               the zenoh user:password dictionary, holding the daemon's user (0600)
  usr/share/doc/amrd/service.md          the document the unit's Documentation= names
and, as root without --prefix, the system user `amrd`.

A file that exists with other content is never overwritten: it is kept and the shipped version is
written beside it as `<file>.dist` (the edited one is the operator's); the credentials, once created,
are kept as they are. An ExecStart the unit's sandbox hides (under /tmp with PrivateTmp, /home with
ProtectHome) is refused. `--dry-run` writes nothing and prints the plan. The plan is a pure function
(`plan`), the shell (`apply`) only writes and reports.
"""
from __future__ import annotations

import os
import pwd
import shutil
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

from amrd.atomicfile import write_atomic
from amrd.cli.install_plan import (DAEMON_USER, NAME_RE, bind_unit, build_name, bus_channels, credentials,
                                   interpreter_note, interpreter_of, is_path, network_file, sandbox_problem)
from amrd.build.config import load_build
from amrd.build.config import parse_build

SOURCE_DIRS = ("data/service",)  # inside the amrd package (a wheel); a checkout's systemd/ otherwise


class InstallError(Exception):
    pass


@dataclass(frozen=True)
class Item:
    """One file to install: `dest` relative to the prefix, its content, mode, group ('amrd' or None), owner
    ('amrd' or None: root) and whether an existing file is left as it is (credentials: created once)."""

    dest: str
    content: bytes
    mode: int
    group: str | None = None
    owner: str | None = None
    create_only: bool = False


def service_files() -> Path:
    """Where the shipped service files are: the package's data (wheel) or the checkout's systemd/ folder."""
    pkg = Path(__file__).resolve().parents[1]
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
    """The build for the service: a file given by path as it is (the user's sections kept); the shipped example
    (paper-n8 on can0) as it is; for another shipped build its geometry and control with the example's service
    sections (can, zenoh, realtime)."""
    if is_path(build):
        return Path(build).read_bytes()
    example = (src / "amrd.yaml").read_bytes()
    if build == "paper-n8":
        return example
    import yaml


    doc = dict(load_build(build).raw)
    service = yaml.safe_load(example)
    for sec in ("can", "zenoh", "realtime"):
        if sec in service:
            doc[sec] = service[sec]
    head = (f"# Robot build for the service: /etc/amrd/{build}.yaml (AMRD_BUILD in amrd.service), the shipped\n"
            f"# build {build!r} with the service's can0 / zenoh / real-time sections. Check: amrd check-config FILE\n")
    return (head + yaml.safe_dump(doc, sort_keys=False)).encode()


def plan(src: Path, amrd_exe: str, build: str = "paper-n8", password: str | None = None) -> list[Item]:
    """The files to install for `build` (a shipped name or a file), the unit's ExecStart pointing at `amrd_exe`;
    `password`: the daemon's zenoh password (None: a fresh random one)."""
    import yaml


    name = build_name(build)
    content = build_file(src, build)
    b = parse_build(yaml.safe_load(content), f"{name}.yaml")
    channels = bus_channels(b.can)
    unit = (src / "amrd.service").read_text()
    unit = unit.replace("/opt/amrd/venv/bin/amrd", amrd_exe)
    unit = unit.replace("Environment=AMRD_BUILD=paper-n8", f"Environment=AMRD_BUILD={name}")
    unit = bind_unit(unit, channels)
    zenoh_conf, users = credentials((src / "zenoh-robot.json5").read_text(), password)
    items = [Item("etc/systemd/system/amrd.service", unit.encode(), 0o644)]
    items += [Item(f"etc/systemd/network/80-{ch}.network", network_file(ch, b.can, name).encode(), 0o644)
              for ch in channels]
    items += [
        Item(f"etc/amrd/{name}.yaml", content, 0o640, "amrd"),
        Item("etc/amrd/zenoh-robot.json5", zenoh_conf.encode(), 0o600, DAEMON_USER, DAEMON_USER, create_only=True),
        Item("etc/amrd/zenoh-users.txt", users.encode(), 0o600, DAEMON_USER, DAEMON_USER, create_only=True),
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
    """Write the items under `prefix`; returns {dest: outcome}. Ownership (amrd) only for prefix '/'."""
    system = prefix == Path("/")
    ids = None
    if system and not dry_run:
        try:
            pw = pwd.getpwnam("amrd")
            ids = (pw.pw_uid, pw.pw_gid)
        except KeyError:
            ids = None
    done = {}
    for it in items:
        path = prefix / it.dest
        what = _outcome(path, it.content)
        uid = ids[0] if ids and it.owner else None
        gid = ids[1] if ids and it.group else None
        if what == "kept" and it.create_only:
            line = f"kept   {path} (created at the first install; never replaced)"
        elif what == "kept":
            dist = path.with_name(path.name + ".dist")
            line = f"kept   {path} (edited; the shipped version {'would go' if dry_run else 'is'} in {dist.name})"
            if not dry_run:
                write_atomic(dist, it.content, it.mode, gid, uid)
        elif what == "same":
            line = f"same   {path}"
        else:
            line = f"{'would write' if dry_run else 'wrote'}  {path}"
            if not dry_run:
                write_atomic(path, it.content, it.mode, gid, uid)
        done[it.dest] = what
        print(line, file=out)
    return done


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


def next_steps(prefix: Path, name: str) -> str:
    etc = prefix / "etc/amrd"
    return "\n".join([
        "next:",
        f"  1. edit {etc}/{name}.yaml: node ids, geometry, limits of THIS robot; check it with "
        f"`amrd check-config {etc}/{name}.yaml`",
        f"  2. add zenoh users (user:password lines) to {etc}/zenoh-users.txt (it holds the daemon's own user) and "
        f"review the roles in {etc}/zenoh-robot.json5 (docs/zenoh-security.md)",
        "  3. systemctl daemon-reload && systemctl enable --now systemd-networkd amrd",
        "  4. journalctl -u amrd -f; then commission the segments before the first start",
    ])


def _exec_start(args) -> tuple[str, dict[str, str]]:
    """The amrd the unit runs and the paths the service must see to start it (program, interpreter, package)."""
    if args.exec_start:
        exe = str(Path(args.exec_start).absolute())
        paths = {"ExecStart": exe}
    else:
        exe = str(Path(sys.argv[0]).resolve()) if Path(sys.argv[0]).name == "amrd" else shutil.which("amrd")
        exe = exe or str(Path(sys.executable).parent / "amrd")
        paths = {"ExecStart": exe, "the amrd package": str(Path(__file__).resolve().parents[1])}
    interp = interpreter_of(exe)
    if interp:
        paths["its interpreter"] = interp
    return exe, paths


def _fail(msg: str) -> int:
    print(f"amrd install-service: {msg}".splitlines()[0], file=sys.stderr)
    return 2


def install_command(args) -> int:
    prefix = Path(args.prefix or "/")
    try:
        if not prefix.is_absolute():
            prefix = prefix.resolve()
        if prefix == Path("/") and not args.dry_run and os.geteuid() != 0:
            return _fail("needs root to install into / (or use --prefix DIR / --dry-run)")
        from amrd.build.config import ConfigError, load_build

        try:
            load_build(args.build)
        except ConfigError as e:
            return _fail(f"--build {args.build!r} is not a valid build: {e}")
        name = build_name(args.build)
        if not NAME_RE.match(name):
            return _fail(f"--build {args.build}: the build name {name!r} (the file's stem) must be letters, digits, "
                         f"'.', '_' or '-': rename the file")
        src = service_files()
        exe, paths = _exec_start(args)
        # staged under --prefix, the amrd found on this host is not the robot's unless named by --exec-start
        staged = prefix != Path("/") and not args.exec_start
        problem = None if staged else sandbox_problem((src / "amrd.service").read_text(), paths)
        if problem:
            return _fail(problem)
        items = plan(src, exe, args.build)
        print(f"amrd install-service: {'plan (nothing written)' if args.dry_run else 'installing'} under {prefix}"
              f", ExecStart={exe}")
        note = interpreter_note(paths.get("its interpreter"))
        if note:
            print(f"note   {note}")
        if prefix == Path("/"):
            ensure_user(args.dry_run)
        else:
            print("user   amrd not created under --prefix (the install on the robot, as root and without "
                  "--prefix, creates it)")
        apply(items, prefix, args.dry_run)
        print(next_steps(prefix, name))
    except BrokenPipeError:  # stdout closed by its reader: quiet_pipe ends the process
        raise
    except (InstallError, OSError) as e:
        return _fail(f"{e.strerror}: {e.filename}" if isinstance(e, OSError) and e.filename else str(e))
    return 0


def add_install_parser(sub) -> None:
    p = sub.add_parser("install-service", help="install the systemd unit, the CAN network files of the build and "
                                               "/etc/amrd", description=__doc__.split("\n\n")[0])
    p.add_argument("--dry-run", action="store_true", help="print what would be written; write nothing")
    p.add_argument("--prefix", metavar="DIR", help="install under DIR instead of / (no user, no ownership)")
    p.add_argument("--build", default="paper-n8", metavar="NAME|FILE",
                   help="the build the unit runs: a shipped name, or a file (installed as /etc/amrd/STEM.yaml as it "
                        "is) (default paper-n8)")
    p.add_argument("--exec-start", metavar="PATH", help="the amrd program the unit runs (default: this installation's)")
    p.set_defaults(func=install_command)
