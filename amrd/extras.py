"""Optional dependencies, by extra: the robot computer runs the daemon without them.

    plots    matplotlib  (amrd sim --plot, amrctl plot, amr-hil --report figures)
    tui      rich        (amrctl monitor's live view, amrctl status tables)
    hil      pymunk + matplotlib (the HIL plant and its report)
    foxglove foxglove-sdk (amrctl foxglove, MCAP recordings)

`require(module, extra, what)` imports the module or raises `MissingExtra`, whose message is the one
line to show: what needs it and the pip command that installs it.
"""
from __future__ import annotations

import importlib


class MissingExtra(ImportError):
    pass


def require(module: str, extra: str, what: str):
    try:
        return importlib.import_module(module)
    except ImportError as e:
        top = module.split(".")[0]
        raise MissingExtra(f"{what} needs the optional dependency {top!r} ({e.name or top} is not installed): "
                           f"pip install 'amrd[{extra}]'") from None
