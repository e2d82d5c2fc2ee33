"""What a line of a text recording is, when python-can's reader gave no frame for it.

Recordings hold more than frames: CANoe/CANalyzer ASC files log bus statistics, chip status,
J1939 transport-protocol reassemblies, system and environment variables, trigger blocks; PCAN
TRC files log status, error-counter and event lines. python-can's readers skip those without a
word. canest names each such line by its kind (counted in the replay summary's
``skipped_lines``), counts the ones that are error or overload frames with the error frames,
and reports a line that should have given a frame but did not.

:func:`line_kind` gives, for a recording's base suffix, a function ``(text, line number) ->``

- ``FRAME``: the line should give a frame (one that gives none is an input error);
- ``ERROR_FRAME``: an error or overload frame python-can does not return (counted as an error
  frame);
- ``None``: a header, comment or blank line (nothing to count);
- any other string: the kind of a line that carries no frame (counted by kind).
"""
from __future__ import annotations

import re
from typing import Callable, Optional

FRAME = "frame"
ERROR_FRAME = "error_frame"

_ASC_HEADER = re.compile(r"^(date|base|internal events logged|no internal events logged|//)", re.I)
_ASC_TRIGGER = re.compile(r"^(begin|end)\s+triggerblock", re.I)
_NUM = re.compile(r"^\d+(\.\d*)?$")
_DIRECTION = re.compile(r"\s(Rx|Tx)\s", re.I)

# ASC events after "<time> <channel>": (lower-case prefix, kind)
_ASC_CHANNEL_EVENTS = (
    ("statistic:", "statistic"),
    ("j1939tp", "j1939_tp"),
    ("overloadframe", ERROR_FRAME),
    ("errorframe", ERROR_FRAME),      # python-can returns these; only a damaged one lands here
)
# ASC events right after "<time>": (regex on the rest of the line, kind)
_ASC_TIME_EVENTS = (
    (re.compile(r"^can\s+\d+\s+status:", re.I), "status"),
    (re.compile(r"^(start of measurement|start der messung)", re.I), "start_of_measurement"),
    (re.compile(r"^sv:", re.I), "system_variable"),
    (re.compile(r"^\S+\s+:=", re.I), "environment_variable"),
    (re.compile(r"^log\s+(trigger|direct)", re.I), "log_event"),
    (re.compile(r"^(tfs|tpdiag|lin|fr|flexray|most|eth|kline|afdx|gps)\b", re.I), "other_bus_event"),
)


def _asc_kind(line: str, lineno: int) -> Optional[str]:
    s = line.strip()
    if not s or _ASC_HEADER.match(s):
        return None
    if _ASC_TRIGGER.match(s):
        return "trigger_block"
    parts = s.split(None, 2)
    if not _NUM.match(parts[0]):
        # free text CANoe writes between blocks, unless it looks like a frame (a damaged one)
        return FRAME if _DIRECTION.search(line) else "comment"
    rest = s[len(parts[0]):].strip()
    for rx, kind in _ASC_TIME_EVENTS:
        if rx.match(rest):
            return kind
    if len(parts) >= 3 and (parts[1].isdigit() or parts[1].upper() == "CANFD"):
        tail = parts[2].lower()
        for prefix, kind in _ASC_CHANNEL_EVENTS:
            if tail.startswith(prefix):
                return kind
        if parts[1].upper() == "CANFD" and " errorframe" in f" {tail}":
            return ERROR_FRAME
        return FRAME
    if _DIRECTION.search(line) or len(parts) < 2 or not parts[1].isalpha():
        return FRAME                           # a frame line, damaged or cut short
    return "other_event"                       # "<time> <word> ...": an event of another kind


# PCAN TRC message types (PEAK's "PCAN-Trace Format" document): data, FD and remote frames
# python-can reads; the rest are status/event lines or error frames
_TRC_FRAME_TYPES = {"Rx", "Tx", "DT", "FD", "FB", "FE", "BI", "RR"}
_TRC_KINDS = {"ST": "status", "Warng": "status", "EC": "error_counter", "EV": "event",
              "Event": "event", "ER": ERROR_FRAME, "Error": ERROR_FRAME}


def _trc_kind(line: str, lineno: int) -> Optional[str]:
    s = line.strip()
    if not s or s.startswith(";"):
        return None
    cols = s.split()
    if len(cols) >= 3 and cols[2] in ("FFFFFFFF",):
        return "status"                        # version 1.0: a bus status line has ID FFFFFFFF
    for c in cols[1:5]:
        if c in _TRC_FRAME_TYPES:
            return FRAME
        if c in _TRC_KINDS:
            return _TRC_KINDS[c]
    return FRAME


def line_kind(base: str) -> Callable[[str, int], Optional[str]]:
    """The line classifier for a text format (``.asc .trc .csv .log``)."""
    if base == ".asc":
        return _asc_kind
    if base == ".trc":
        return _trc_kind
    if base == ".csv":         # every line after the column line
        return lambda line, lineno: FRAME if lineno > 1 and line.strip() else None
    return lambda line, lineno: FRAME if line.strip() else None
