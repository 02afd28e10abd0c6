"""The operator's side of `amrctl foxglove`: the daemon's verbs as Foxglove services and its build as
read-only parameters, so that the app's Service Call and Parameters panels work against the robot.

Services `/amr/start`, `/amr/stop`, `/amr/estop`, `/amr/reset`, `/amr/home` (JSON; the request body is the
command's body, `{}` or empty for none): each call is the command sent to the daemon over this amrctl's own
zenoh session (`Link.command`, cmd/<verb>), so the router's ACL roles decide as for `amrctl <verb>`
(docs/zenoh-security.md: a monitor-only user's call gets no reply and fails). The response is the daemon's
result document; a refusal is the call's error (the daemon's one-line reason).

Parameters: every key of the daemon's build as `build.<section>.<key>` (scalars as they are, lists and
documents as JSON text), read-only: a set is answered with the current values.
"""
from __future__ import annotations

import json

from amrd.ctl.link import CtlError

SERVICE_VERBS = ("start", "stop", "estop", "reset", "home")
PREFIX = "/amr/"
_SCHEMA = json.dumps({"type": "object", "description": "the command's body (docs/zenoh-api.md); {} for none"})


def _handler(link, verb: str):
    def call(req) -> bytes:
        raw = bytes(req.payload or b"").strip()
        try:
            body = json.loads(raw) if raw else None
        except json.JSONDecodeError as e:
            raise ValueError(f"{verb}: request is not JSON: {e}") from None
        if body is not None and not isinstance(body, dict):
            raise ValueError(f"{verb}: request must be a JSON object")
        try:
            result = link.command(verb, body or None)
        except CtlError as e:
            raise RuntimeError(str(e)) from None
        return json.dumps({"ok": True, "result": result}, default=str).encode()
    return call


def services(link) -> list:
    """The Foxglove services of SERVICE_VERBS, each a command over `link`."""
    import foxglove
    from foxglove.websocket import Service, ServiceSchema

    req = foxglove.websocket.MessageSchema(encoding="json", schema=foxglove.Schema(
        name="amrd.CommandBody", encoding="jsonschema", data=_SCHEMA.encode()))
    return [Service(name=PREFIX + v, schema=ServiceSchema(name=f"amrd.{v}", request=req), handler=_handler(link, v))
            for v in SERVICE_VERBS]


def _value(v):
    if v is None or isinstance(v, (bool, int, float, str)):
        return v
    return json.dumps(v, separators=(",", ":"), default=str)


def build_parameters(build_doc: dict | None) -> list:
    """The build document as Parameters named build.<section>.<key> (top-level scalars build.<key>)."""
    from foxglove.websocket import Parameter

    out = []
    for sec, body in (build_doc or {}).items():
        if isinstance(body, dict):
            out += [Parameter(f"build.{sec}.{k}", value=_value(v)) for k, v in body.items()]
        else:
            out.append(Parameter(f"build.{sec}", value=_value(body)))
    return out


def listener(params: list):
    """A ServerListener answering get with `params` (all, or those named) and set with the same, unchanged."""
    from foxglove.websocket import ServerListener

    class BuildParameters(ServerListener):
        def on_get_parameters(self, client, param_names, request_id=None):
            return [p for p in params if not param_names or p.name in param_names]

        def on_set_parameters(self, client, parameters, request_id=None):
            names = {p.name for p in parameters}
            return [p for p in params if p.name in names]  # read-only: the values as they are

    return BuildParameters()


__all__ = ["SERVICE_VERBS", "PREFIX", "services", "build_parameters", "listener"]
