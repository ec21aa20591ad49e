"""Progress on stderr for long work, and one-line notes: the same for every front."""
from __future__ import annotations

import sys
import time


def info(message: str) -> None:
    """One note on stderr, `mkm: <message>`."""
    print(f'mkm: {message}', file=sys.stderr)


class Progress:
    """One self-overwriting line on stderr: `label [#####.....] 12/80 best 48.7  3.1s`.

    enabled: None = only when stderr is a terminal. Updates are drawn at most every 0.1 s
    (and always the last one).
    """

    def __init__(self, label: str, total: int, enabled: bool | None = None):
        self.label, self.total = label, total
        self.enabled = sys.stderr.isatty() if enabled is None else enabled
        self.start = time.perf_counter()
        self._last = 0.0

    def update(self, done: int, text: str = '') -> None:
        """Show done of total, with text after the bar."""
        now = time.perf_counter()
        if not self.enabled or (now - self._last < 0.1 and done < self.total):
            return
        self._last = now
        width = 30
        fill = int(width * done / max(self.total, 1))
        bar = '#' * fill + '.' * (width - fill)
        sys.stderr.write(f'\r{self.label} [{bar}] {done}/{self.total} {text} '
                         f'{now - self.start:5.1f}s ')
        sys.stderr.flush()

    def close(self) -> None:
        """End the line."""
        if self.enabled:
            sys.stderr.write('\n')
