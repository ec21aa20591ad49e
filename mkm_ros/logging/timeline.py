"""Which simulator run a sample belongs to, from the run events of its simulator.

A run is bracketed by the simulator's ``start`` and ``end`` RunEvents (mkm_ros.nodes.interface:
run_id, event, kind, stamp_s, n_samples, dt_s, bench_id, ...); its samples are the simulator's
mass_states published between them. Times here are publish (source) times [ns].
"""
from collections import deque

import numpy as np


def _announced_span(event: dict) -> tuple[int, int] | None:
    """Return the sim-time range [ns] a start event announces, or None.

    From stamp_s, n_samples and dt_s, half a step wider each side for rounding.
    """
    try:
        lo, n, dt = float(event['stamp_s']), int(event['n_samples']), float(event['dt_s'])
    except (KeyError, TypeError, ValueError):
        return None
    if not (n > 0 and dt > 0 and np.isfinite(lo)):
        return None
    return round((lo - dt / 2) * 1e9), round((lo + (n - 0.5) * dt) * 1e9)


class RunTimeline:
    """The runs of one simulator, from its run events seen so far [ns].

    A sample belongs to the latest-started run whose start and end events bracket its publish
    (source) time (end unknown = still open). Topics arrive independently and a delayed event
    can arrive after samples published later, so ``decide`` also says whether the answer is
    certain: yes once an event published after the sample is known (one writer delivers in
    order), or when the sample's sim stamp lies in the range an open run's start announced
    (stamp_s + n_samples * dt_s; the simulator's clock runs on across runs). The last
    ``keep_closed`` finished runs are remembered for late samples. ``kinds`` and ``benches``
    map run ids to the start event's ``kind`` and ``bench_id`` ('' when absent).
    """

    def __init__(self, keep_closed: int = 64):
        self._open: dict[str, tuple[int, tuple[int, int] | None]] = {}
        self._closed: deque = deque(maxlen=keep_closed)
        self.kinds: dict[str, str] = {}
        self.benches: dict[str, str] = {}
        self.latest_ns = -1  # publish time of the newest event: complete up to here

    def add_event(self, event: dict, stamp_ns: int):
        """Take in one RunEvent dict published at stamp_ns."""
        run_id, what = str(event.get('run_id')), event.get('event')
        self.latest_ns = max(self.latest_ns, stamp_ns)
        if what == 'start':
            self._open[run_id] = (stamp_ns, _announced_span(event))
            self.kinds[run_id] = str(event.get('kind', ''))
            self.benches[run_id] = str(event.get('bench_id', ''))
        elif what == 'end' and run_id in self._open:
            self._closed.append((run_id, self._open.pop(run_id)[0], stamp_ns))

    def run_at(self, stamp_ns: int) -> str | None:
        """Return the run a sample published at stamp_ns belongs to, as far as known."""
        found = [(s, rid) for rid, (s, _) in self._open.items() if s <= stamp_ns]
        found += [(s, rid) for rid, s, e in self._closed if s <= stamp_ns <= e]
        return max(found)[1] if found else None

    def decide(self, publish_ns: int, sim_stamp_ns: int | None = None) -> tuple[bool, str | None]:
        """(certain, run_id or None) for a sample published at publish_ns."""
        if publish_ns <= self.latest_ns:
            return True, self.run_at(publish_ns)
        if sim_stamp_ns is not None:
            for run_id, (start, span) in self._open.items():
                if span and start <= publish_ns and span[0] <= sim_stamp_ns <= span[1]:
                    return True, run_id
        return False, None
