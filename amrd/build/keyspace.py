"""The robot name R: one chunk of the zenoh key expressions amr/R/... (the keys themselves are in
amrd.payloads). Pure: used by the build schema and the payloads."""
from __future__ import annotations

import re
from typing import Any

from amrd.build.schema import short

# a robot name is one chunk of a zenoh key expression: no '/', no wildcard or special character
# ('*', '$', '?', '#'), no space; kept to a portable set so it is also a file and unit name
ROBOT_NAME_RE = re.compile(r"[A-Za-z0-9_.-]{1,64}")


def robot_name_problem(name: Any) -> str | None:
    """None if `name` is a usable robot name R (in amr/R/...), else what is wrong and what to use."""
    if not isinstance(name, str) or not ROBOT_NAME_RE.fullmatch(name):
        return (f"got {short(name)}, expected 1..64 characters of A-Z a-z 0-9 _ . - (no '/', '*', '$', '?', '#' "
                f"or space: the name is one chunk of the key expression amr/R/...)")
    return None
