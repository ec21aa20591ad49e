"""Reading the files a user names: regular files only, bounded in size, checked before reading.

A FIFO would block the reader until a writer comes, a link to /dev/zero never ends and a 1 GiB
file exhausts memory, so every input file is opened without blocking, checked on the open
descriptor (``fstat``: no race with a file swapped after a path check) and read to at most
its limit. Errors are one InputError line naming the file and never quoting its content.
"""
from __future__ import annotations

import os
import stat

from mkm_ros.errors import InputError

MiB = 1 << 20
DATA_LIMIT = 64 * MiB  # a crash-data table or channel file: 1 MHz for 2 s fits
CONFIG_LIMIT = 1 * MiB  # a parameter YAML or a fit JSON

_KINDS = ((stat.S_ISDIR, 'folder'), (stat.S_ISCHR, 'character device'),
          (stat.S_ISBLK, 'block device'), (stat.S_ISFIFO, 'pipe (FIFO)'),
          (stat.S_ISSOCK, 'socket'))


def file_kind(mode: int) -> str:
    """'regular file', 'folder', 'character device', 'pipe (FIFO)', ... of an st_mode."""
    if stat.S_ISREG(mode):
        return 'regular file'
    return next((name for test, name in _KINDS if test(mode)), 'special file')


def read_bytes(path, what: str = 'file', limit: int = DATA_LIMIT) -> bytes:
    """Return the content of the regular file at path, at most limit bytes (else InputError)."""
    name = os.fspath(path)
    try:
        fd = os.open(name, os.O_RDONLY | os.O_NONBLOCK | getattr(os, 'O_CLOEXEC', 0))
    except FileNotFoundError:
        raise InputError(f'{name}: file not found') from None
    except IsADirectoryError:
        raise InputError(f'{name}: {what} is a folder, not a file') from None
    except OSError as exc:
        raise InputError(f'{name}: cannot read ({exc.strerror})') from None
    try:
        mode = os.fstat(fd).st_mode
        if not stat.S_ISREG(mode):
            raise InputError(f'{name}: {what} is a {file_kind(mode)}, not a regular file')
        if os.fstat(fd).st_size > limit:
            raise InputError(f'{name}: {what} is larger than the limit of {_size(limit)}')
        chunks, total = [], 0
        while True:
            chunk = os.read(fd, min(1 << 20, limit + 1 - total))
            if not chunk:
                break
            chunks.append(chunk)
            total += len(chunk)
            if total > limit:  # grew while being read
                raise InputError(f'{name}: {what} is larger than the limit of {_size(limit)}')
        return b''.join(chunks)
    except OSError as exc:
        raise InputError(f'{name}: cannot read ({exc.strerror})') from None
    finally:
        os.close(fd)


def read_text(path, what: str = 'file', limit: int = DATA_LIMIT,
              encoding: str = 'utf-8-sig') -> str:
    """read_bytes decoded (default UTF-8, a leading byte-order mark dropped)."""
    data = read_bytes(path, what, limit)
    try:
        return data.decode(encoding)
    except UnicodeDecodeError as exc:
        label = 'UTF-8' if encoding.startswith('utf-8') else encoding
        raise InputError(f'{os.fspath(path)}: {what} is not {label} text (invalid byte at '
                         f'offset {exc.start})') from None


def _size(n: int) -> str:
    return f'{n / MiB:g} MiB' if n >= MiB else f'{n} bytes'
