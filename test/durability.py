"""SIGKILL `mkm fit` at random moments and check its outputs (issue 8).

Each output is the complete old file or the complete new one: never partial, never 0 bytes.
Used by test_durability.py (a short loop) and benchmarks/sigkill_fit.py (the README figures).
The checks read the files with json and the PNG chunk layout, not with the package.
"""
from __future__ import annotations

import json
import os
import signal
import struct
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
OUTPUTS = ('f.json', 'f_acceleration.png', 'f_deformation.png', 'f_convergence.png')  # at least
FIT = ['fit', '--particles', '10', '--iterations', '10', '--quiet']


def complete_png(data: bytes) -> bool:
    """Tell whether data is a PNG whose chunks have their declared length, ending with IEND."""
    if not data.startswith(b'\x89PNG\r\n\x1a\n'):
        return False
    pos = 8
    while pos + 12 <= len(data):
        length, kind = struct.unpack('>I4s', data[pos:pos + 8])
        pos += 12 + length
        if kind == b'IEND':
            return pos == len(data)
    return False


def complete(path: Path) -> bool:
    """Tell whether the output at path holds a whole JSON document or a whole PNG."""
    data = path.read_bytes()
    if path.suffix == '.json':
        try:
            json.loads(data, parse_constant=lambda c: 1 / 0)
        except (ValueError, ZeroDivisionError):
            return False
        return True
    return complete_png(data)


@dataclass
class Tally:
    """What the kills left behind."""

    kills: int = 0
    before_write: int = 0  # every output still the old file, no temporary file yet
    writing_temps: int = 0  # every output still the old file, temporary files written
    mid_commit: int = 0  # some outputs replaced, some not: killed between the renames
    after_write: int = 0  # every output replaced
    damaged: list = field(default_factory=list)  # (kill, file, why)
    temp_left: int = 0  # hidden .<name>.<pid>.*.tmp files a kill left
    temp_now: int = 0  # of those, still there at the end (the next commit removes them)
    run_s: float = 0.0  # a complete run, uninterrupted

    def lines(self) -> list[str]:
        return [f'{self.kills} SIGKILLs of `mkm fit` (a complete run takes {self.run_s:.2f} s)',
                f'  killed before writing: {self.before_write}, while writing the temporary '
                f'files: {self.writing_temps}, between the renames: {self.mid_commit}, after '
                f'writing: {self.after_write}',
                f'  partial or 0-byte outputs: {len(self.damaged)}; hidden temporary files '
                f'left by a kill: {self.temp_left}, still there after the loop: '
                f'{self.temp_now}']


def _env() -> dict:
    return dict(os.environ, PYTHONPATH=str(ROOT), MPLBACKEND='Agg')


def _start(folder: Path) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, '-m', 'mkm_ros', *FIT, '--json',
                             str(folder / 'f.json')], env=_env(), stdin=subprocess.DEVNULL,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


def _wait_for_writing(folder: Path, proc: subprocess.Popen, limit_s: float, old: set) -> None:
    """Wait for the commit to begin.

    Returns once a new temporary output file (not in old) appears in folder, or the process
    ends, or limit_s passes.
    """
    end = time.perf_counter() + limit_s
    while time.perf_counter() < end and proc.poll() is None:
        if any(e.name.endswith('.tmp') and e.name not in old for e in os.scandir(folder)):
            return
        time.sleep(0.0005)


def kill_loop(folder: Path, kills: int, seed: int = 8) -> Tally:
    """Run `mkm fit` once to completion, then `kills` times killed; inspect the outputs.

    Every other kill comes at a random moment in [0.4, 1.1] x the complete run's time, the
    others 0-20 ms after the first temporary output file appears (inside the commit).
    """
    rng = np.random.default_rng(seed)
    tally = Tally()
    t0 = time.perf_counter()
    assert _start(folder).wait(120) == 0, 'the uninterrupted run failed'
    tally.run_s = time.perf_counter() - t0
    outputs = sorted(p.name for p in folder.iterdir() if not p.name.startswith('.'))
    assert set(OUTPUTS) <= set(outputs), outputs
    seen: set = set()
    for k in range(kills):
        inodes = {n: os.stat(folder / n).st_ino for n in outputs}
        proc = _start(folder)
        if k % 2:
            _wait_for_writing(folder, proc, 4 * tally.run_s + 10, seen)
            time.sleep(float(rng.uniform(0.0, 0.02)))
        else:
            time.sleep(float(rng.uniform(0.4, 1.1)) * tally.run_s)
        proc.send_signal(signal.SIGKILL)
        proc.wait(60)
        tally.kills += 1
        replaced = 0
        for name in outputs:
            path = folder / name
            if not path.exists():
                tally.damaged.append((k, name, 'missing'))
            elif path.stat().st_size == 0 or not complete(path):
                tally.damaged.append((k, name, f'partial ({path.stat().st_size} bytes)'))
            replaced += os.stat(path).st_ino != inodes[name] if path.exists() else 0
        temps = {p.name for p in folder.glob('.*.tmp')}
        if replaced == 0:
            tally.before_write += not (temps - seen)
            tally.writing_temps += bool(temps - seen)
        elif replaced == len(outputs):
            tally.after_write += 1
        else:
            tally.mid_commit += 1
        tally.temp_left += len(temps - seen)
        seen = temps
    tally.temp_now = len(list(folder.glob('.*.tmp')))
    return tally
