"""What `amrd check-config` and `amrd run` both require of a build beyond its schema (`amrd.build.config`).

A build that parses is a valid kinematic model (the simulation and the benchmarks use builds of up
to 32 axes); to run on the robot it must also have

* a mode table that builds (every mode keeps at least 3 constraint rows, eq 24);
* CAN node ids (`can.node_ids`, default 1..n) that the protocol can address: 1..MAX_NODES of
  `firmware_protocol` (the DBC attribute AmrMaxNodes), so every Command encodes;
* a `zenoh.config_file` that exists (relative paths are taken from the working directory, as `run`
  does).

Both commands call `check_runnable`, so what one accepts the other runs.
"""
from __future__ import annotations

from pathlib import Path

from amrd.build.config import Build, ConfigError, load_build
from amrd.build.schema import short
from amrd.model.modes import mode_table
import firmware_protocol


def max_node_id(fd: bool = False) -> int:
    """The protocol's highest node id (firmware_protocol reads it from the DBC): protocol 1
    (classic CAN) or, with `fd`, protocol 2 (CAN FD)."""

    return int(firmware_protocol.protocol(2 if fd else 1).MAX_NODES)


def runnable_problems(build: Build) -> list[tuple[str, str]]:
    """(key path, message) for each reason `build` cannot run; [] if it can."""

    problems: list[tuple[str, str]] = []
    try:
        mode_table(build)
    except ValueError as e:
        problems.append(("", str(e)))
    hi = max_node_id(bool(build.can.fd))
    ids = build.can.node_ids
    if ids is None:
        if build.n > hi:
            problems.append(("can.node_ids", f"default ids 1..{build.n} (geometry.n) exceed the protocol's 1..{hi}: "
                                             f"a bus addresses at most {hi} nodes"))
    else:
        bad = [i for i in ids if not 1 <= i <= hi]
        if bad:
            problems.append(("can.node_ids", f"got {short(bad)}, expected ids in the protocol's range 1..{hi}"))
    cf = build.zenoh.config_file
    if cf is not None and not Path(cf).is_file():
        what = "is a directory" if Path(cf).is_dir() else "does not exist"
        problems.append(("zenoh.config_file", f"{short(cf, 100)} {what}: give an existing zenoh JSON5 file or null"))
    return problems


def check_runnable(build: Build, source: str) -> None:
    """Raise ConfigError (naming `source`) listing every reason `build` cannot run."""
    problems = runnable_problems(build)
    if problems:
        raise ConfigError(problems, source)


def load_runnable(name_or_path) -> Build:
    """load_build + check_runnable: the build `check-config` reports on and `run` runs."""
    b = load_build(name_or_path)
    check_runnable(b, str(name_or_path))
    return b
