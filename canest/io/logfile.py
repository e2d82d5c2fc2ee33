"""Recordings through python-can's readers: every format python-can reads, chosen by suffix.

``.asc .blf .csv .db .log .mf4 .trc`` (and ``.gz`` of the text ones). A reader that fails part-way
(truncated BLF, garbled ASC line, corrupt MF4) ends the recording there with a reported issue that
says after how many frames and where; every frame read before it is kept.
"""
from __future__ import annotations

import logging
from pathlib import Path
from typing import Iterator

import can

from ..frame import Frame, FrameBatch
from .candump import LineIssue, ParseResult

log = logging.getLogger(__name__)

PYTHON_CAN_SUFFIXES = (".asc", ".blf", ".csv", ".db", ".log", ".mf4", ".trc")


def _channel_name(ch) -> str:
    if ch is None or ch == "":
        return "can0"
    if isinstance(ch, int):
        return f"can{ch}"
    return str(ch)


def iter_python_can(path: Path, batch_size: int = 65536, progress=None) -> Iterator[ParseResult]:
    try:
        reader = can.LogReader(str(path))
    except ImportError as e:
        raise_hint = f"{path}: cannot read this format: {e}"
        if path.suffix.lower() == ".mf4":
            raise_hint += " (install the mf4 extra: pip install 'canest[mf4]')"
        res = ParseResult(FrameBatch.empty())
        res.issues.append(LineIssue(0, raise_hint))
        yield res
        return
    except Exception as e:  # python-can raises various types on a broken header
        res = ParseResult(FrameBatch.empty())
        res.issues.append(LineIssue(0, f"cannot open as {path.suffix} recording: {type(e).__name__}: {e}"))
        yield res
        return
    frames: list[Frame] = []
    n = 0
    remote = errors = 0
    it = iter(reader)
    try:
        while True:
            try:
                msg = next(it)
            except StopIteration:
                break
            except Exception as e:
                res = ParseResult(FrameBatch.from_frames(frames) if frames else FrameBatch.empty())
                res.remote_frames, res.error_frames = remote, errors
                where = f"after frame {n}"
                res.issues.append(LineIssue(n + 1, f"recording is truncated or corrupt {where}: "
                                            f"{type(e).__name__}: {e}"))
                yield res
                return
            if msg.is_remote_frame:
                remote += 1
                continue
            if msg.is_error_frame:
                errors += 1
                continue
            frames.append(Frame.from_can_message(msg, _channel_name(msg.channel)))
            n += 1
            if len(frames) >= batch_size:
                res = ParseResult(FrameBatch.from_frames(frames))
                res.remote_frames, res.error_frames = remote, errors
                remote = errors = 0
                frames = []
                if progress is not None:
                    progress(None)
                yield res
    finally:
        try:
            reader.stop()
        except Exception:  # pragma: no cover - best effort close
            pass
    res = ParseResult(FrameBatch.from_frames(frames) if frames else FrameBatch.empty())
    res.remote_frames, res.error_frames = remote, errors
    yield res
