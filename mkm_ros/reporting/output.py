"""The one path every output file takes: checked before the work, written atomically after it.

Rules (issue 8), the same for every front (the `mkm` verbs and the nodes):

- An output never replaces an input: an output path that resolves to an input, or names the
  same file (st_dev, st_ino: a hard link, a bind mount), is refused before any work.
- Only regular files are replaced. An output that names an existing folder, character or block
  device, pipe (FIFO) or socket is refused, never written in place: writing a FIFO blocks until
  a reader comes, and replacing a device (``/dev/null`` as root) damages the system.
- Each file appears complete or not at all: it is rendered in memory, written to a hidden
  temporary file in the target's folder, fsynced and renamed over the target (``os.replace``).
  A symbolic link is followed: its target is what gets replaced.
- All the outputs of one command are committed together, after the work has succeeded: when any
  write fails (disk full, read-only file system) none is renamed into place, the temporary files
  are removed and folders created for them are removed again.
- JSON is strict (RFC 8259): a non-finite number (NaN, ±inf, e.g. a percentage error against
  a data value of 0) is written as ``null``; numpy scalars and arrays become JSON numbers/lists.

A SIGKILL can only leave a complete old file or a complete new one, plus at worst a hidden
``.<name>.<pid>.*.tmp`` file beside it, which the next commit to that name removes once
process <pid> is gone.
"""
from __future__ import annotations

import io
import json
import math
import os
import stat
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable

from mkm_ros.errors import InputError
from mkm_ros.files import file_kind

PNG_DPI = 110


@dataclass(frozen=True)
class _File:
    """A path as given (for messages), its resolved form and its file identity if it exists."""

    shown: str
    resolved: Path
    identity: tuple[int, int] | None

    @classmethod
    def of(cls, path) -> '_File':
        shown = os.fspath(path)
        resolved = Path(os.path.realpath(shown))
        try:
            st = os.stat(resolved)
            identity = (st.st_dev, st.st_ino)
        except OSError:
            identity = None
        return cls(shown, resolved, identity)


def finite_json(value: Any) -> Any:
    """Return value with non-finite floats as None and numpy values as plain Python ones."""
    if isinstance(value, dict):
        return {str(k): finite_json(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [finite_json(v) for v in value]
    if hasattr(value, 'tolist') and not isinstance(value, (str, bytes)):  # numpy array/scalar
        return finite_json(value.tolist())
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def json_text(data: Any) -> str:
    """Strict JSON (indent 2, non-finite numbers as null, see finite_json)."""
    return json.dumps(finite_json(data), indent=2, allow_nan=False) + '\n'


def figure_png(fig) -> bytes:
    """Render a matplotlib figure as PNG bytes; closed if pyplot manages it."""
    buf = io.BytesIO()
    fig.savefig(buf, format='png', dpi=PNG_DPI)
    if 'matplotlib.pyplot' in sys.modules:
        sys.modules['matplotlib.pyplot'].close(fig)
    return buf.getvalue()


class Outputs:
    """The output files of one command, checked against its inputs and committed together.

    inputs: (label, path) pairs of everything the command reads, e.g. ('--acd', 'a.csv');
    a path that does not exist is still protected by name. Typical use::

        out = Outputs([('--acd', acd_path), ('--config', cfg)])
        json_path = out.claim(args.json, '--json')      # before the work: InputError if bad
        ...                                             # the work
        out.add_json(json_path, result)                 # rendered in memory
        out.commit()                                    # every file written, or none
    """

    def __init__(self, inputs: Iterable[tuple[str, Any]] = ()):
        self._inputs: list[tuple[str, _File]] = []
        self._claims: dict[Path, str] = {}
        self._staged: list[tuple[_File, str, bytes]] = []
        self.protect(inputs)

    def protect(self, inputs: Iterable[tuple[str, Any]]) -> None:
        """Add (label, path) inputs that no output may replace."""
        for label, path in inputs:
            if path is not None and os.fspath(path) != '':
                self._inputs.append((label, _File.of(path)))

    def claim(self, path, label: str, create_folders: bool = False) -> Path:
        """Check an output file now (before the work); returns it as a Path.

        Refused with InputError: an input, an existing non-regular file, a name already
        claimed by another output, a folder that is missing (unless create_folders, then its
        nearest existing ancestor must be a writable folder) or not writable.
        """
        f = self._check(path, label, create_folders)
        if f.resolved in self._claims:
            raise InputError(f'{f.shown}: named by both {self._claims[f.resolved]} and {label}; '
                             'every output needs a file of its own')
        self._claims[f.resolved] = label
        return Path(path)

    def claim_folder(self, path, label: str) -> Path:
        """Check an output folder (created at commit when missing); returns it as a Path."""
        shown = os.fspath(path)
        resolved = Path(os.path.realpath(shown))
        if resolved.exists() and not resolved.is_dir():
            raise InputError(f'{shown}: {label} exists and is not a folder')
        self._writable_folder(shown, resolved, label, create=True)
        return Path(path)

    def add_bytes(self, path, data: bytes, label: str | None = None) -> None:
        """Stage data for path (written at commit)."""
        f = _File.of(path)
        self._staged.append((f, label or self._claims.get(f.resolved, 'output'), bytes(data)))

    def add_text(self, path, text: str, label: str | None = None) -> None:
        """Stage UTF-8 text (newlines as given)."""
        self.add_bytes(path, text.encode('utf-8'), label)

    def add_json(self, path, data: Any, label: str | None = None) -> None:
        """Stage strict JSON (see json_text)."""
        self.add_text(path, json_text(data), label)

    def add_figure(self, path, fig, label: str | None = None) -> None:
        """Stage a matplotlib figure as PNG."""
        self.add_bytes(path, figure_png(fig), label)

    @property
    def staged(self) -> list[Path]:
        """The staged paths, as given, in order."""
        return [Path(f.shown) for f, _, _ in self._staged]

    def commit(self) -> list[Path]:
        """Write every staged file atomically, or none of them; returns the paths as given.

        Every target is checked again first (an input or a special file may have appeared
        since the claim). InputError on any failure, after removing what was prepared.
        """
        temps: list[tuple[str, Path]] = []
        made: list[Path] = []
        current, ok = None, False
        try:
            for f, label, _ in self._staged:
                current = f
                self._check(f.shown, label, create_folders=True)
            for f, label, data in self._staged:
                current = f
                made += _make_folders(f.resolved.parent)
                temps.append((_write_temp(f.resolved, data), f.resolved))
            for tmp, target in temps:
                os.replace(tmp, target)
            ok = True
        except OSError as exc:
            raise InputError(f'{current.shown}: cannot write ({exc.strerror or exc})') from None
        finally:
            if not ok:
                for tmp, _ in temps:
                    _unlink(tmp)
                for folder in reversed(made):
                    _rmdir(folder)
        done = self.staged
        self._staged = []
        return done

    def _check(self, path, label: str, create_folders: bool) -> _File:
        if path is None or os.fspath(path) == '':
            raise InputError(f'{label}: empty output path')
        f = _File.of(path)
        for in_label, src in self._inputs:
            if f.resolved == src.resolved or (f.identity is not None
                                              and f.identity == src.identity):
                same = '' if src.shown == f.shown else f' ({src.shown})'
                raise InputError(f'{f.shown}: {label} would overwrite the input {in_label}{same}; '
                                 'an output never replaces an input')
        try:
            mode = os.stat(f.resolved).st_mode
        except FileNotFoundError:
            mode = None
        except OSError as exc:
            raise InputError(f'{f.shown}: {label}: cannot check the output ({exc.strerror})') \
                from None
        if mode is not None and not stat.S_ISREG(mode):
            raise InputError(f'{f.shown}: {label} names a {file_kind(mode)}, not a regular file; '
                             'outputs only replace regular files')
        self._writable_folder(f.shown, f.resolved.parent, label, create_folders)
        return f

    @staticmethod
    def _writable_folder(shown: str, folder: Path, label: str, create: bool) -> None:
        existing = folder
        while create and not existing.exists() and existing != existing.parent:
            existing = existing.parent
        if not existing.is_dir():
            what = 'is not a folder' if existing.exists() else 'does not exist'
            raise InputError(f'{shown}: {label}: output folder {existing} {what}')
        if not os.access(existing, os.W_OK | os.X_OK):
            raise InputError(f'{shown}: {label}: output folder {existing} is not writable')


def _make_folders(folder: Path) -> list[Path]:
    """Create folder and its missing parents; returns those created, outermost first."""
    missing = []
    while not folder.exists():
        missing.append(folder)
        folder = folder.parent
    for m in reversed(missing):
        m.mkdir()
    return list(reversed(missing))


def _remove_stale_temps(target: Path) -> None:
    """Remove the temporary files of target left by writers that were killed."""
    try:
        entries = list(os.scandir(target.parent))
    except OSError:
        return
    prefix = f'.{target.name}.'
    for entry in entries:
        pid = entry.name[len(prefix):].split('.', 1)[0]
        if entry.name.startswith(prefix) and entry.name.endswith('.tmp') and pid.isdigit():
            try:
                os.kill(int(pid), 0)
            except ProcessLookupError:  # its writer is gone
                _unlink(entry.path)
            except OSError:  # alive under another user, or unknowable: keep it
                pass


def _write_temp(target: Path, data: bytes) -> str:
    _remove_stale_temps(target)
    fd, tmp = tempfile.mkstemp(dir=target.parent, prefix=f'.{target.name}.{os.getpid()}.',
                               suffix='.tmp')
    try:
        with os.fdopen(fd, 'wb') as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes 0600; outputs are ordinary files
    except BaseException:
        _unlink(tmp)
        raise
    return tmp


def _unlink(path: str) -> None:
    try:
        os.unlink(path)
    except OSError:
        pass


def _rmdir(path: Path) -> None:
    try:
        path.rmdir()
    except OSError:
        pass


def write_json(path, data: Any, inputs: Iterable[tuple[str, Any]] = (),
               label: str = 'output') -> Path:
    """One strict JSON file, atomically, refusing inputs and special files (see Outputs)."""
    out = Outputs(inputs)
    out.claim(path, label)
    out.add_json(path, data)
    return out.commit()[0]


def write_text(path, text: str, inputs: Iterable[tuple[str, Any]] = (),
               label: str = 'output') -> Path:
    """One UTF-8 text file, atomically, refusing inputs and special files (see Outputs)."""
    out = Outputs(inputs)
    out.claim(path, label)
    out.add_text(path, text)
    return out.commit()[0]


def check_output(path, inputs: Iterable[tuple[str, Any]] = (), label: str = 'output') -> Path:
    """Fail now (InputError) if path could not be written later by write_json/write_text."""
    return Outputs(inputs).claim(path, label)
