"""An append-only log of msgpack entries on disk, that a process killed mid-write can read back.

Each entry is one msgpack map, written with one `write` to a file opened for appending; a
process killed by SIGKILL loses nothing that `append` returned from (the data is in the
operating system's page cache), and `fsync=True` also survives the machine losing power, at
about one disk flush per entry. A torn last entry (the process killed inside `write`) was never
acknowledged by its writer: `read` drops it and cuts the file back to the last whole entry, so
that what is appended next follows a whole one.
"""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Any

import msgpack

MAX_ENTRY_BYTES = 1 << 30


class JournalError(ValueError):
    """A journal that is not a sequence of msgpack maps (not a torn tail: damage)."""


def read(path: Path, repair: bool = True, settle_s: float = 0.0) -> list[dict[str, Any]]:
    """Every whole entry of the journal at `path` (none if there is no file), in order.

    A torn last entry is cut off the file with `repair` (a reader beside a live writer must
    not repair: what looks torn to it is an entry being written). `settle_s`: a reader that
    takes a journal over from another process, which may still be finishing a write, reads
    a torn tail again after this long before it repairs it."""
    entries, whole, size = _entries(path)
    if whole < size and settle_s > 0:
        time.sleep(settle_s)
        entries, whole, size = _entries(path)
    if repair and whole < size:  # a torn tail: the unpacker waits for the rest, never come
        with open(path, "r+b") as f:
            f.truncate(whole)
    return entries


def _entries(path: Path) -> tuple[list[dict[str, Any]], int, int]:
    """The whole entries, the bytes they span, the file's size."""
    if not path.exists():
        return [], 0, 0
    size = path.stat().st_size
    entries: list[dict[str, Any]] = []
    whole = 0
    with open(path, "rb") as f:
        unpacker = msgpack.Unpacker(f, raw=False, max_buffer_size=MAX_ENTRY_BYTES)
        try:
            for entry in unpacker:
                if not isinstance(entry, dict):
                    raise JournalError(f"{path}: entry {len(entries)} is not a map")
                entries.append(entry)
                whole = unpacker.tell()
        except (msgpack.FormatError, msgpack.StackError, ValueError) as exc:
            if isinstance(exc, JournalError):
                raise
            raise JournalError(f"{path}: entry {len(entries)} does not decode: {exc}") from None
    return entries, whole, max(size, whole)


class Journal:
    """Appends entries to one file (created with its directory)."""

    def __init__(self, path: Path, fsync: bool = False, fresh: bool = False) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        self.path = path
        self.fsync = fsync
        self._file = open(path, "wb" if fresh else "ab")  # noqa: SIM115 (closed by close())

    def append(self, entry: dict[str, Any]) -> None:
        self._file.write(msgpack.packb(entry, use_bin_type=True))
        self._file.flush()
        if self.fsync:
            os.fsync(self._file.fileno())

    def close(self) -> None:
        self._file.close()
