"""Zenoh endpoint syntax, checked before zenoh sees it (zenoh's own error is a Rust parse trace).

An endpoint is `PROTO/ADDRESS[?metadata][#config]`; for the IP transports ADDRESS is HOST:PORT
(HOST a name, an IPv4 address or a bracketed IPv6 address, PORT 0..65535), e.g. tcp/127.0.0.1:7447.
Pure: used by the build schema, the zenoh config builder and amrctl's flags.
"""
from __future__ import annotations

import re

IP_PROTOCOLS = ("tcp", "udp", "tls", "quic", "ws")
OTHER_PROTOCOLS = ("unixsock-stream", "unixpipe", "vsock", "serial")
EXAMPLE = "tcp/127.0.0.1:7447"
_HOST = re.compile(r"^(\[[0-9A-Fa-f:.%a-zA-Z0-9]+\]|[A-Za-z0-9_.-]+)$")


def endpoint_problem(ep) -> str | None:
    """None if `ep` is a well-formed endpoint, else what is wrong and the expected form (one line)."""
    if not isinstance(ep, str) or not ep.strip():
        return f"endpoint {ep!r}: expected PROTO/HOST:PORT, e.g. {EXAMPLE}"
    head = ep.split("#", 1)[0].split("?", 1)[0]
    proto, sep, addr = head.partition("/")
    if not sep:
        return f"endpoint {ep!r}: no protocol; expected PROTO/HOST:PORT, e.g. {EXAMPLE}"
    if proto in OTHER_PROTOCOLS:
        return None if addr else f"endpoint {ep!r}: no address after {proto}/"
    if proto not in IP_PROTOCOLS:
        return (f"endpoint {ep!r}: unknown protocol {proto!r}; expected one of "
                f"{', '.join(IP_PROTOCOLS + OTHER_PROTOCOLS)} (e.g. {EXAMPLE})")
    host, sep, port = addr.rpartition(":")
    if not sep or not host or not _HOST.match(host):
        return f"endpoint {ep!r}: expected {proto}/HOST:PORT, e.g. {EXAMPLE}"
    if not port.isdigit() or not 0 <= int(port) <= 65535:
        return f"endpoint {ep!r}: port {port!r} is not a number in 0..65535 (e.g. {EXAMPLE})"
    return None


class EndpointError(ValueError):
    """A malformed endpoint; the message names it and the expected form."""


def check_endpoints(eps, what: str = "endpoint") -> list[str]:
    """The endpoints as a list, or EndpointError on the first malformed one."""
    eps = list(eps)
    for ep in eps:
        p = endpoint_problem(ep)
        if p:
            raise EndpointError(f"{what}: {p}")
    return eps
