"""The file under the MCAP recorder: whole writes or none, and disk space kept to finalise.

mcap's ``Writer`` keeps its indexes in memory and writes each record with one ``write`` call;
a failed write (ENOSPC half-way through a chunk) leaves a torn record and a Writer whose state
no longer matches the file, so the file can never get its summary. ``DurableFile`` is
hand-written for crash safety only:
  - every write reaches the OS at once (``os.write``, no user-space buffer), so a SIGKILL loses
    nothing that was written;
  - a write either lands whole or the file is cut back to where it began, so the file always
    ends on a record boundary (readable up to there by ``recover``);
  - ``reserve(nbytes)`` holds disk space in an anonymous temporary file on the same file
    system; when a write fails for lack of space, the reserve is given back and the write is
    tried once more, so the recorder can still write what it holds and the summary.
    ``disk_full`` then holds the error that used the reserve up.
"""
import errno
import os
import tempfile

NO_SPACE = (errno.ENOSPC, errno.EDQUOT)
_os_write = os.write             # module-level so fault-injection tests can replace them
_fallocate = os.posix_fallocate


class DurableFile:
    """A new file at ``path`` (O_EXCL: an existing file is never touched), written in place.

    Supports what ``mcap.writer.Writer`` needs: ``write``, ``tell``, ``flush``. Opening errors
    are OSError (the caller words them).
    """

    def __init__(self, path: str):
        self.path = path
        self._fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_CLOEXEC, 0o666)
        self._offset = 0
        self._spare = None   # the reserve: an unnamed file, freed by the OS even after SIGKILL
        self.reserved = 0    # bytes held in the reserve
        self.disk_full: OSError | None = None
        self.chunks = 0      # Chunk records written (opcode 0x06)

    def write(self, data) -> int:
        """Write all of data or nothing; on ENOSPC use the reserve once, then raise."""
        data = bytes(data)
        try:
            self._write_all(data)
        except OSError as err:
            self._cut_back()
            if err.errno not in NO_SPACE or self._spare is None:
                raise
            self.release_reserve()
            self.disk_full = err
            try:
                self._write_all(data)
            except OSError:
                self._cut_back()
                raise
        if data[:1] == b'\x06':
            self.chunks += 1
        return len(data)

    def _write_all(self, data: bytes):
        view, done = memoryview(data), 0
        while done < len(data):
            done += _os_write(self._fd, view[done:])
        self._offset += len(data)

    def _cut_back(self):
        """Drop a torn tail: the file ends where the failed write began."""
        os.ftruncate(self._fd, self._offset)
        os.lseek(self._fd, self._offset, os.SEEK_SET)

    def tell(self) -> int:
        return self._offset

    def flush(self):
        """Nothing to do: every write already reached the OS."""

    def reserve(self, nbytes: int):
        """Hold at least nbytes of disk space for finalising (OSError ENOSPC if not free)."""
        if nbytes <= self.reserved:
            return
        if self._spare is None:
            self._spare = tempfile.TemporaryFile(dir=os.path.dirname(self.path) or '.',
                                                 prefix='.mkm_reserve_')
        try:
            _fallocate(self._spare.fileno(), self.reserved, nbytes - self.reserved)
        except OSError as err:
            if err.errno not in (errno.EOPNOTSUPP, errno.EINVAL):
                raise
            os.pwrite(self._spare.fileno(), bytes(nbytes - self.reserved), self.reserved)
        self.reserved = nbytes

    def release_reserve(self):
        """Give the reserved space back to the file system."""
        if self._spare is not None:
            self._spare.close()
            self._spare, self.reserved = None, 0

    def close(self):
        """Release the reserve and close the file; safe to call more than once."""
        self.release_reserve()
        if self._fd >= 0:
            fd, self._fd = self._fd, -1
            os.close(fd)
