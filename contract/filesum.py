"""The graph file's byte checksum: a fixed header in the HDF5 user block (the file's first
``HEADER_SIZE`` bytes, which the HDF5 library never reads) holding the sha256 of every byte after it.

The reader verifies it on the bytes in memory before anything parses them, so a corrupt file is
refused by a hash, never by the HDF5 library (which can hang or crash on damaged metadata); the
verified bytes are then the ones parsed, so the file cannot change in between. The writer creates
the file with a user block of this size, closes it, then fills in the header (before the atomic
rename, so a reader never sees a file without it). docs/graph-file.md describes the layout.
"""
from __future__ import annotations

import hashlib
import re

__all__ = ["HEADER_SIZE", "MAGIC", "header", "verify", "HDF5_SIGNATURE"]

HEADER_SIZE = 512                       # the HDF5 user block: a power of two >= 512
MAGIC = b"gbmpc-graphs file-sha256 "    # then 64 hex digits and a newline; the rest of the block is zeros
HDF5_SIGNATURE = b"\x89HDF\r\n\x1a\n"
_LINE = re.compile(rb"gbmpc-graphs file-sha256 ([0-9a-f]{64})\n")


def header(body: bytes) -> bytes:
    """The user block for a file whose bytes after it are ``body``."""
    return header_for_digest(hashlib.sha256(body).hexdigest().encode())


def verify(data: bytes) -> str | None:
    """None if ``data`` (a whole file) carries a header matching its bytes; else the problem in words."""
    if len(data) <= HEADER_SIZE:
        if data.startswith(MAGIC[:8]):
            return f"truncated: {len(data)} bytes, shorter than its header"
        return "not a readable HDF5 file (truncated or not HDF5?): too short"
    block = bytes(data[:HEADER_SIZE])
    if not block.startswith(MAGIC):
        if block.startswith(HDF5_SIGNATURE):
            return ("not a gbmpc graph file: an HDF5 file without the gbmpc header (another program's file, "
                    "or a graph file written before file checksums)")
        if block.startswith(MAGIC[:8]):
            return "file checksum mismatch: its header is damaged (the file is corrupt)"
        return "not a readable HDF5 file (truncated or not HDF5?): no gbmpc header"
    m = _LINE.match(block)
    if m is None or block != header_for_digest(m.group(1)):
        return "file checksum mismatch: its header is damaged (the file is corrupt)"
    actual = hashlib.sha256(memoryview(data)[HEADER_SIZE:]).hexdigest().encode()
    if actual != m.group(1):
        return (f"file checksum mismatch (header sha256 {m.group(1)[:12].decode()}..., bytes hash to "
                f"{actual[:12].decode()}...): the file is truncated, corrupt or was changed after it was written")
    return None


def header_for_digest(hexdigest: bytes) -> bytes:
    """The user block holding ``hexdigest`` (64 lower-case hex digits as bytes)."""
    line = MAGIC + hexdigest + b"\n"
    return line + b"\0" * (HEADER_SIZE - len(line))
