"""DBCs that cantools refuses only for statements about signals the DBC does not define.

cantools refuses a whole DBC when a value table (``VAL_``) or a signal value type
(``SIG_VALTYPE_``) names a message or signal that no ``BO_``/``SG_`` defines ("unused VAL_
entries in DBC"). Such a statement carries no frame layout: it describes nothing that exists.
Third-party DBCs hold them after a signal was renamed or removed. canest then loads the DBC
without exactly those statements (the ones cantools' error names, nothing else), with one
warning per statement naming its line; every ``BO_`` and ``SG_`` stays as written. Comments
(``CM_``) about missing signals cantools already ignores. Any other error stays an error.
"""
from __future__ import annotations

import logging
import re
from pathlib import Path

LOG = logging.getLogger("canest.config")

_UNUSED = re.compile(r"unused (?:VAL_|SIG_VALTYPE_) entries in DBC:")
_ENTRY = re.compile(r"\b(VAL_|SIG_VALTYPE_) (\d+) ([A-Za-z_][A-Za-z0-9_]*)")
_WHAT = {"VAL_": "value table", "SIG_VALTYPE_": "value type"}


def orphans(error: Exception) -> list[tuple[str, int, str]]:
    """``(keyword, frame id, signal)`` of each statement cantools' ``error`` names as unused;
    empty when the error is of another kind."""
    text = str(error)
    m = _UNUSED.search(text)
    if not m:
        return []
    return [(k, int(i), s) for k, i, s in _ENTRY.findall(text[m.end():])]


def _statements(text: str, keyword: str, frame_id: int, signal: str):
    """Spans of the statements ``keyword frame_id signal ...;`` (quoted strings may hold ';')."""
    rx = re.compile(rf"(?m)^[ \t]*{keyword}[ \t]+{frame_id}[ \t]+{re.escape(signal)}\b(?:\"[^\"]*\"|[^\";])*;")
    return [(m.start(), m.end()) for m in rx.finditer(text)]


def _blank(text: str, start: int, end: int) -> str:
    """The statement replaced by spaces, its newlines kept (later line numbers stay right)."""
    return text[:start] + re.sub(r"[^\n]", " ", text[start:end]) + text[end:]


def _describe(db, keyword: str, frame_id: int, signal: str) -> str:
    what = f"{_WHAT[keyword]} of a signal the DBC does not define"
    try:
        msg = db.get_message_by_frame_id(frame_id & 0x1FFFFFFF)
    except KeyError:
        return f"{what} (no message has frame ID {frame_id})"
    return f"{what} (message {msg.name}, frame ID {frame_id}, has no signal {signal})"


def load_without_orphans(path: Path, error: Exception, strict: bool):
    """Load the DBC at ``path`` without the orphan statements ``error`` (cantools' refusal) names,
    warning about each by line. Raises ``error`` when it is not such a refusal, or when a named
    statement cannot be found in the file."""
    import cantools

    if path.suffix.lower() != ".dbc" or not orphans(error):
        raise error
    text = path.read_text(encoding="cp1252", errors="replace")     # as cantools reads a DBC
    removed: list[tuple[int, str, int, str]] = []
    for _ in range(4):                   # VAL_ is checked before SIG_VALTYPE_: two rounds at most
        found = orphans(error)
        if not found:
            raise error
        for kw, fid, sig in found:
            spans = _statements(text, kw, fid, sig)
            if not spans:
                raise error
            for start, end in spans:
                removed.append((text.count("\n", 0, start) + 1, kw, fid, sig))
                text = _blank(text, start, end)
        try:
            db = cantools.database.load_string(text, database_format="dbc", strict=strict)
            break
        except Exception as e:  # noqa: BLE001 - cantools raises several types
            error = e
    else:
        raise error
    for line, kw, fid, sig in sorted(removed):
        LOG.warning("%s: line %d: %s %d %s: ignored: %s", path, line, kw, fid, sig,
                    _describe(db, kw, fid, sig))
    return db
