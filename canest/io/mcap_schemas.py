"""JSON schemas of canest's MCAP channels, written so that Foxglove plots every field with no setup.

Foxglove turns a channel's JSON schema into the field list its Plot panel and message-path
completion use, and refuses a schema it cannot read: every object must list its ``properties``,
every field must have one ``type`` (``number``, ``integer``, ``boolean``, ``string``, ``object``,
``array``) or be an enum of numbers (``oneOf`` of ``const``). So the channels whose keys depend on
the DBC or the estimators (``/signals/<MESSAGE>``, ``/estimates/<estimator>``, ``/roles``) get a
schema of their own, listing their keys, named ``<kind>.<name>`` (Foxglove keeps one field list per
schema name); :func:`schema_kind` gives the kind back. JSON has no NaN or inf, and Foxglove's
``number`` admits no ``null`` in its schema: a decoded signal that is not finite is left out of its
message; an estimate's ``value``, ``std`` and ``t_updated`` are always written (the contract's
keys), ``null`` when not finite, and declared ``number``.

Times are ``timestamp`` ``{sec, nsec}`` (what Foxglove reads as a time) and a float ``t`` (seconds)
for easy plotting; every message's log time is its ``t``. Topics:

- ``/can/frame_batches`` — raw frames, many per message, columnar (``canest.CanFrameBatch``,
  :mod:`canest.io.frame_batches`); ``canest replay`` reads these back, and the one-frame
  ``/can/frames`` messages (``canest.CanFrame``) of files written that way, which the live
  Foxglove view serves.
- ``/signals/<MESSAGE>`` — decoded signals of one DBC message, DBC units
  (``canest.DecodedMessage.<MESSAGE>``): ``signals.<SIGNAL>``.
- ``/estimates/<estimator>`` — estimates (``canest.Estimates.<estimator>``):
  ``estimates.<key>.{value, std, valid, t_updated}``.
- ``/roles`` — the config's role → signal mapping, once per file (``canest.Roles``), and the
  wheel radius a ``per_wheel_radius`` role divides by (``wheel_radius_m``, where the writer knew it).
- ``/gps`` — GNSS fixes from the ``gps_*`` roles (Foxglove's ``foxglove.LocationFix``: the Map panel).
- ``/log`` — events (Foxglove's ``foxglove.Log``): invalid frames, gaps, warnings.
"""
from __future__ import annotations

import json
from functools import lru_cache
from pathlib import Path

from .frame_batches import SCHEMA as FRAME_BATCH, SCHEMA_NAME as FRAME_BATCH_SCHEMA_NAME

_FOXGLOVE_DIR = Path(__file__).with_name("foxglove")

TIME = {"type": "object", "title": "time",
        "properties": {"sec": {"type": "integer", "minimum": 0},
                       "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999}},
        "required": ["sec", "nsec"]}
T = {"type": "number", "description": "time in s (the same instant as timestamp)"}

CAN_FRAME = {
    "title": "canest.CanFrame", "type": "object",
    "properties": {
        "timestamp": TIME, "t": T,
        "channel": {"type": "string"}, "id": {"type": "integer"},
        "extended": {"type": "boolean"}, "fd": {"type": "boolean"},
        "brs": {"type": "boolean", "description": "CAN FD bit rate switch (on CAN FD frames only)"},
        "esi": {"type": "boolean", "description": "CAN FD error state indicator (on CAN FD frames only)"},
        "dlc": {"type": "integer"}, "data": {"type": "string", "description": "payload, hex"},
    },
    "required": ["timestamp", "channel", "id", "extended", "fd", "data"],
}

_NUMBER = {"type": "number"}
# value, std and t_updated are always there: a number, or null when it is not finite (not
# estimated yet, an undefined or unbounded std). Foxglove's schema reader takes one type per
# field, so the schema says "number" (the Plot panel leaves a gap at a null).
_EST = {"type": "object",
        "properties": {"value": {"type": "number", "description": "null when not finite"},
                       "std": {"type": "number", "description": "standard deviation; null when "
                                                                "not finite (undefined or unbounded)"},
                       "valid": {"type": "boolean"},
                       "t_updated": {"type": "number", "description": "time of the last update, s; "
                                                                      "null when not finite"}},
        "required": ["value", "std", "valid", "t_updated"]}

ROLE_BINDING = {
    "type": "object",
    "properties": {
        "signal": {"type": "string", "description": "MESSAGE.SIGNAL of the DBC"},
        "channel": {"type": "string", "description": "the only channel it is read on; '' for any"},
        "unit": {"type": "string", "description": "unit of the DBC value"},
        "si_unit": {"type": "string", "description": "unit of the role's value"},
        "factor": {"type": "number"}, "per_wheel_radius": {"type": "boolean"},
        "scale": {"type": "number"}, "offset": {"type": "number"},
    },
    "required": ["signal", "channel", "unit", "si_unit", "factor", "per_wheel_radius", "scale", "offset"],
    "description": "SI = (DBC value * factor) [/ wheel radius] * scale + offset",
}


def decoded_message_schema(message: str, signals) -> dict:
    """The schema of ``/signals/<message>``: one number per DBC signal (a signal is absent from a
    message where a multiplexer leaves it out or its value is not finite)."""
    return {
        "title": f"canest.DecodedMessage.{message}", "type": "object",
        "properties": {
            "timestamp": TIME, "t": T, "channel": {"type": "string"},
            "valid": {"type": "boolean"}, "reason": {"type": "string"},
            "signals": {"type": "object", "properties": {s: _NUMBER for s in signals},
                        "additionalProperties": _NUMBER},
        },
        "required": ["timestamp", "t", "channel", "valid", "reason", "signals"],
    }


def estimates_schema(estimator: str, names) -> dict:
    """The schema of ``/estimates/<estimator>``: ``estimates.<name>.{value, std, valid, t_updated}``."""
    return {
        "title": f"canest.Estimates.{estimator}", "type": "object",
        "properties": {"timestamp": TIME, "t": T,
                       "estimates": {"type": "object", "properties": {n: _EST for n in names},
                                     "additionalProperties": _EST}},
        "required": ["timestamp", "t", "estimates"],
    }


def roles_schema(roles) -> dict:
    """The schema of ``/roles``: ``roles.<role>`` is where the role's value comes from."""
    return {
        "title": "canest.Roles", "type": "object",
        "properties": {"timestamp": TIME, "t": T,
                       "roles": {"type": "object", "properties": {r: ROLE_BINDING for r in roles},
                                 "additionalProperties": ROLE_BINDING},
                       "wheel_radius_m": {"type": "number", "description": "the vehicle's wheel "
                                          "radius: divides a per_wheel_radius signal"}},
        "required": ["timestamp", "t", "roles"],
    }


@lru_cache(maxsize=None)
def foxglove_schema(name: str) -> dict:
    """Foxglove's published JSON schema ``foxglove.<Name>`` (shipped in ``canest/io/foxglove/``)."""
    prefix = "foxglove."
    if not name.startswith(prefix):
        raise KeyError(name)
    path = _FOXGLOVE_DIR / f"{name[len(prefix):]}.json"
    if not path.is_file():
        raise KeyError(name)
    return json.loads(path.read_text())


SCHEMAS = {"canest.CanFrame": CAN_FRAME, FRAME_BATCH_SCHEMA_NAME: FRAME_BATCH}
KINDS = ("canest.DecodedMessage", "canest.Estimates", "canest.Roles", "canest.CanFrame")


def schema_kind(name: str) -> str:
    """``canest.Estimates`` of ``canest.Estimates.velocity`` (and of ``canest.Estimates``), the
    same for the other per-channel kinds; any other name as it is."""
    for k in KINDS:
        if name == k or name.startswith(k + "."):
            return k
    return name


def schema_bytes(name: str) -> bytes:
    if name in SCHEMAS:
        return json.dumps(SCHEMAS[name]).encode()
    return json.dumps(foxglove_schema(name)).encode()
