"""Reading a user's file whole within a size limit: a scenario TOML, a weather CSV.

Only a regular file is read. A FIFO, a device such as ``/dev/zero``, a socket or a
directory is refused by its ``stat`` before it is opened (and the file is opened
non-blocking, in case it was swapped meanwhile), so nothing waits for a writer or reads
without end. A file larger than its limit is refused by its size, and reading stops one
chunk past the limit should it grow meanwhile. A gzip file is inflated chunk by chunk and
refused as soon as its text passes the limit, never inflated whole: a 1 MB gzip file of
zeros inflates to 1 GiB. Imports nothing of the package: each caller turns
:class:`UserFileError` into its own error, naming the file and what to do.
"""

from __future__ import annotations

import gzip
import io
import os
import stat
from pathlib import Path
from typing import BinaryIO

CHUNK_BYTES = 1 << 20
"""Bytes read or inflated at a time [B]."""


class UserFileError(ValueError):
    """A file that is not a regular file or is larger than its limit. The message says
    which (and the limit) but not the file's name, which the caller adds."""


class NotRegularFile(UserFileError):
    """A directory, FIFO, device or socket where a regular file is needed."""


class TooLarge(UserFileError):
    """A file, or the text it inflates to, larger than its limit."""


def fmt_bytes(n: int) -> str:
    """A size in the largest binary unit it reaches, e.g. ``1 << 20`` -> ``"1 MiB"``."""
    for unit, size in (("GiB", 1 << 30), ("MiB", 1 << 20), ("KiB", 1 << 10)):
        if n >= size:
            value = n / size
            return f"{value:.0f} {unit}" if value.is_integer() or value >= 10 else (
                f"{value:.1f} {unit}")
    return f"{n} bytes"


def _kind(mode: int) -> str:
    if stat.S_ISDIR(mode):
        return "a directory"
    if stat.S_ISFIFO(mode):
        return "a FIFO (named pipe)"
    if stat.S_ISCHR(mode):
        return "a character device"
    if stat.S_ISBLK(mode):
        return "a block device"
    if stat.S_ISSOCK(mode):
        return "a socket"
    return "a special file"


def read_regular_file(path: str | Path, max_bytes: int) -> bytes:
    """The bytes of a regular file of at most ``max_bytes``.

    Raises
    ------
    NotRegularFile
        If ``path`` is not a regular file (checked before it is opened).
    TooLarge
        If the file is larger than ``max_bytes``.
    OSError
        If the file cannot be found or read.
    """
    mode = os.stat(path).st_mode
    if not stat.S_ISREG(mode):
        raise NotRegularFile(f"it is {_kind(mode)}, not a regular file")
    fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0))
    with os.fdopen(fd, "rb", buffering=0) as f:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):  # replaced between the stat and the open
            raise NotRegularFile(f"it is {_kind(st.st_mode)}, not a regular file")
        if st.st_size > max_bytes:
            raise TooLarge(f"the file is {fmt_bytes(st.st_size)}, more than the limit of "
                           f"{fmt_bytes(max_bytes)}")
        return _read_at_most(f, max_bytes, "the file grew past the limit of {} as it was read")


def gunzip_at_most(data: bytes, max_bytes: int) -> bytes:
    """``data`` (gzip, one or more members) inflated, in chunks, to at most ``max_bytes``.

    Raises
    ------
    TooLarge
        As soon as the inflated text passes ``max_bytes``.
    OSError, EOFError, zlib.error
        If ``data`` is not gzip or is truncated.
    """
    with gzip.GzipFile(fileobj=io.BytesIO(data)) as f:
        return _read_at_most(f, max_bytes, "the file inflates to more than the limit of {}")


def _read_at_most(f: BinaryIO, max_bytes: int, what: str) -> bytes:
    chunks, n = [], 0
    while chunk := f.read(CHUNK_BYTES):
        n += len(chunk)
        if n > max_bytes:
            raise TooLarge(what.format(fmt_bytes(max_bytes)))
        chunks.append(chunk)
    return b"".join(chunks)
