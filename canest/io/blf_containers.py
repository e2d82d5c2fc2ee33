"""The top-level objects of a BLF file, each container checked before its bytes are used.

python-can inflates each container without checking that the zlib stream ended, so a damaged
container can give wrong bytes and no error. :class:`CheckedBLF` reads the containers one by one
and hands over only what inflated completely; python-can's ``BLFReader`` reads it as a file
(:mod:`canest.io.logfile`), canest's array reader takes the inflated bytes as they come
(:mod:`canest.io.blf`, which overrides :meth:`CheckedBLF._emit`).
"""
from __future__ import annotations


class CheckedBLF:
    """A BLF file as python-can's reader should see it: every container checked first.

    python-can inflates each container without checking that the zlib stream ended, so a
    damaged container can give wrong bytes and no error. Here each top-level object is read
    on its own: a zlib container must inflate completely to its declared size, else it is left
    out and reported at its byte offset; after a gap the next container is handed over
    uncompressed from its first object header (an object split across the gap is lost, never
    misread); a container cut off by the end of the file gives what it holds up to the cut.
    Objects other than containers pass through as they are."""

    def __init__(self, fh, size: int, header_size: int, col):
        self.fh, self.size, self.col = fh, size, col
        fh.seek(0)
        self.header = fh.read(header_size)
        self.buf = bytearray(self.header)
        self.pos = header_size               # next top-level object in the file
        self.resync = False                  # after a gap: start at the next object header
        self.gap = False                     # a gap: end this reader (its split object is lost)
        self.at = header_size                # offset of the object being handed out

    def _issue(self, where: int, msg: str) -> None:
        self.col.issue(where, msg, unit="byte")

    def _container(self, data: bytes) -> bytes:
        import struct

        body = struct.pack("<H6xL4x", 0, len(data)) + data
        n = 16 + len(body)
        return struct.pack("<4sHHLL", b"LOBJ", 16, 1, n, 10) + body + bytes(n % 4)

    def _next_object(self) -> bool:
        import struct
        import zlib

        if self.pos + 16 > self.size:
            if self.pos < self.size:
                self._issue(self.pos, f"file is truncated: {self.size - self.pos} bytes of an "
                            f"object header at the end")
            return False
        self.fh.seek(self.pos)
        head = self.fh.read(16)
        sig, _hs, _hv, obj_size, obj_type = struct.unpack("<4sHHLL", head)
        if sig != b"LOBJ" or obj_size < 16:
            nxt = next_object_at(self.fh, self.pos + 1, self.size)
            self._issue(self.pos, f"no BLF object here (signature {sig!r}, size {obj_size}): "
                        f"skipped {nxt - self.pos} bytes to the next object")
            self.pos, self.resync = nxt, True
            return self._gap()
        start, end = self.pos, self.pos + obj_size
        self.at = start
        body = head + self.fh.read(obj_size - 16)
        cut = end > self.size
        self.pos = end + obj_size % 4
        if obj_type != 10:
            # BLF since version 2 keeps every object in containers (python-can reads nothing
            # else at the top level): another type here is a damaged container header
            self._issue(start, f"object at byte {start} is of type {obj_type}, not a container: "
                        f"skipped")
            self.resync = True
            return self._gap() if not cut else False
        if len(body) < 32:
            self._issue(start, "file is truncated inside a container header")
            return False
        method, usize = struct.unpack_from("<H6xL4x", body, 16)
        raw = body[32:]
        if method == 2:
            z = zlib.decompressobj()
            try:
                data = z.decompress(raw)
                ok = z.eof and not z.unused_data.strip(b"\x00") and len(data) == usize
            except zlib.error as e:
                data, ok = b"", False
                why = str(e)
            else:
                why = (f"inflates to {len(data)} of {usize} bytes" if len(data) != usize
                       else "its zlib stream does not end")
            if cut:
                # a cut container: what inflated up to the cut is right (deflate output is a
                # prefix), a corrupt one gives nothing
                self._issue(start, f"file is truncated: the container at byte {start} ends at "
                            f"byte {end}, the file at byte {self.size} (frames up to the cut are kept)")
                if data:
                    self._emit(data)
                return False
            if not ok:
                self._issue(start, f"damaged container at byte {start}..{end}: {why}; its "
                            f"frames are left out")
                self.resync = True
                return self._gap()
            self._emit(data)
            return True
        if method == 0:
            data = raw[:usize] if usize else raw
            if cut:
                self._issue(start, f"file is truncated: the container at byte {start} ends at "
                            f"byte {end}, the file at byte {self.size}")
            self._emit(data)
            return not cut
        self._issue(start, f"container at byte {start} has an unknown compression method {method}")
        self.resync = True
        return self._gap() if not cut else False

    def _gap(self) -> bool:
        """End the current python-can reader here: the object it holds a part of is lost, and a
        fresh reader (no leftover bytes) starts at the next object header."""
        self.gap = self.pos < self.size
        return False

    def restart(self) -> None:
        self.gap = False
        self.buf = bytearray(self.header) + self.buf

    def _resynced(self, data: bytes):
        """``data`` from its first object header after a gap (None: all of it belongs to an
        object the gap split); ``data`` itself otherwise."""
        if self.resync:
            i = data.find(b"LOBJ")
            if i < 0:
                return None
            data, self.resync = data[i:], False
        return data

    def _emit(self, data: bytes) -> None:
        data = self._resynced(data)
        if data is not None:
            self.buf += self._container(data)

    def read(self, n: int = -1) -> bytes:
        while (n < 0 or len(self.buf) < n) and self._next_object():
            pass
        if n < 0:
            n = len(self.buf)
        out = bytes(self.buf[:n])
        del self.buf[:n]
        return out

    def close(self) -> None:
        pass


def next_object_at(fh, pos: int, size: int) -> int:
    """Offset of the next b"LOBJ" at or after ``pos`` (``size`` if none)."""
    fh.seek(pos)
    tail = b""
    base = pos
    while True:
        chunk = fh.read(1 << 16)
        if not chunk:
            return size
        buf = tail + chunk
        i = buf.find(b"LOBJ")
        if i >= 0:
            return base - len(tail) + i
        tail = buf[-3:]
        base += len(chunk)
