"""`--version` of amrd, amrctl and amr-hil: the package version and the versions of the two wire contracts."""
from __future__ import annotations

import argparse
import sys
from importlib import metadata
from amrd.payloads import PAYLOAD_VERSION
from firmware_protocol.codec import PROTOCOL_VERSION


def package_version() -> str:
    try:
        return metadata.version("amrd")
    except metadata.PackageNotFoundError:  # running from a source tree that was never installed
        return "0+unknown"


def version_string(prog: str) -> str:
    """e.g. 'amrd 0.1.0 (CAN protocol 1, zenoh payload 1)'."""


    return f"{prog} {package_version()} (CAN protocol {PROTOCOL_VERSION}, zenoh payload {PAYLOAD_VERSION})"


class VersionAction(argparse.Action):
    """`--version` computed when asked for: building a parser does not load the DBC files."""

    def __init__(self, option_strings, prog: str, dest=argparse.SUPPRESS, default=argparse.SUPPRESS,
                 help="show the version (package, CAN protocol, zenoh payload) and exit"):
        super().__init__(option_strings, dest, nargs=0, default=default, help=help)
        self.prog = prog

    def __call__(self, parser, namespace, values, option_string=None):
        print(version_string(self.prog), file=sys.stdout)
        parser.exit()
