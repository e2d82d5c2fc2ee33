"""JSON schemas of canest's MCAP channels (Foxglove plots JSON-encoded messages by field path).

Times are ``{sec, nsec}`` where Foxglove expects a time, and also a float ``t`` for easy plotting.
Topics:

- ``/can/frames`` — raw frames (schema ``canest.CanFrame``); ``canest replay`` reads these back.
- ``/signals/<MESSAGE>`` — decoded signals of one DBC message, DBC units (``canest.DecodedMessage``).
- ``/roles`` — role values in SI at each decoded frame (``canest.RoleSample``).
- ``/estimates/<estimator>`` — estimates (``canest.Estimates``): value, std, valid, t_updated each.
- ``/log`` — events (``foxglove.Log``): invalid frames, gaps, warnings.
"""
from __future__ import annotations

import json

TIME = {"type": "object", "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}},
        "required": ["sec", "nsec"]}

CAN_FRAME = {
    "title": "canest.CanFrame", "type": "object",
    "properties": {
        "timestamp": TIME, "t": {"type": "number"},
        "channel": {"type": "string"}, "id": {"type": "integer"},
        "extended": {"type": "boolean"}, "fd": {"type": "boolean"},
        "dlc": {"type": "integer"}, "data": {"type": "string", "description": "payload, hex"},
    },
    "required": ["timestamp", "channel", "id", "extended", "fd", "data"],
}

DECODED_MESSAGE = {
    "title": "canest.DecodedMessage", "type": "object",
    "properties": {
        "timestamp": TIME, "t": {"type": "number"}, "channel": {"type": "string"},
        "valid": {"type": "boolean"}, "reason": {"type": "string"},
        "signals": {"type": "object", "additionalProperties": {"type": ["number", "null"]}},
    },
}

ROLE_SAMPLE = {
    "title": "canest.RoleSample", "type": "object",
    "properties": {
        "timestamp": TIME, "t": {"type": "number"},
        "values": {"type": "object", "additionalProperties": {"type": ["number", "null"]}},
        "valid": {"type": "object", "additionalProperties": {"type": "boolean"}},
    },
}

_EST = {"type": "object", "properties": {"value": {"type": ["number", "null"]},
                                         "std": {"type": ["number", "null"]},
                                         "valid": {"type": "boolean"},
                                         "t_updated": {"type": ["number", "null"]}}}
ESTIMATES = {
    "title": "canest.Estimates", "type": "object",
    "properties": {"timestamp": TIME, "t": {"type": "number"},
                   "estimates": {"type": "object", "additionalProperties": _EST}},
}

FOXGLOVE_LOG = {
    "title": "foxglove.Log", "type": "object",
    "properties": {
        "timestamp": TIME,
        "level": {"type": "integer", "description": "1 DEBUG 2 INFO 3 WARNING 4 ERROR 5 FATAL"},
        "message": {"type": "string"}, "name": {"type": "string"},
        "file": {"type": "string"}, "line": {"type": "integer"},
    },
}

SCHEMAS = {
    "canest.CanFrame": CAN_FRAME,
    "canest.DecodedMessage": DECODED_MESSAGE,
    "canest.RoleSample": ROLE_SAMPLE,
    "canest.Estimates": ESTIMATES,
    "foxglove.Log": FOXGLOVE_LOG,
}


def schema_bytes(name: str) -> bytes:
    return json.dumps(SCHEMAS[name]).encode()
