"""`--version` of amrd, amrctl and amr-hil: the package version and the versions of the two wire contracts."""
from __future__ import annotations

from importlib import metadata


def package_version() -> str:
    try:
        return metadata.version("amrd")
    except metadata.PackageNotFoundError:  # running from a source tree that was never installed
        return "0+unknown"


def version_string(prog: str) -> str:
    """e.g. 'amrd 0.1.0 (CAN protocol 1, zenoh payload 1)'."""
    from firmware_protocol.codec import PROTOCOL_VERSION

    from .payloads import PAYLOAD_VERSION

    return f"{prog} {package_version()} (CAN protocol {PROTOCOL_VERSION}, zenoh payload {PAYLOAD_VERSION})"
