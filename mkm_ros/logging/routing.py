"""What the logger does with each message: record it (for which run), drop it, or hold it.

A message is held until run events settle the question. Pure logic: the logger node feeds it.

Bench rule (CONTRACTS.md, equality always): run events, progress and results are kept only when
their JSON ``bench_id`` equals the logger's own ('' when absent). A message without a bench
field (mass states, /clock, best_error) is kept only from a source that has published a
matching run event or progress; mass states only inside one of that source's runs of this
bench. A *source* is the publishing process (DDS participant; see the logger node).

Which run a sample belongs to comes from its simulator's own events (RunTimeline per simulator
namespace and source). Topics arrive in no fixed order, so a sample whose run is not yet
certain is held (``Route.WAIT``) and asked about again; ``settle=True`` forces an answer.
"""
import json
from dataclasses import dataclass, field
from enum import Enum

from mkm_ros.logging.timeline import RunTimeline

EVALUATION = 'evaluation'


class Role(Enum):
    """What a recorded topic is to the router."""

    EVENT = 'run_event'     # simulator RunEvent JSON (std_msgs/String)
    STATE = 'mass_states'   # simulator samples (JointState), inside runs
    TAGGED = 'tagged'       # optimizer JSON with bench_id: progress, result
    UNTAGGED = 'untagged'   # from a known source only: /clock, best_error


class Route(Enum):
    """What to do with a message."""

    WRITE = 'write'
    DROP = 'drop'
    WAIT = 'wait'


@dataclass
class Decision:
    """A route: WRITE (to run_id's file, None = the session's), DROP or WAIT; why: drops."""

    route: Route
    run_id: str | None = None
    why: str = ''
    event: dict | None = field(default=None, repr=False)  # the parsed run event, if one


def parse_json(text: str) -> dict | None:
    """Parse a JSON object; None for anything else."""
    try:
        value = json.loads(text)
    except ValueError:
        return None
    return value if isinstance(value, dict) else None


class Router:
    """Decides for each message (see the module docstring).

    bench_id: the logger's own; record_evaluations: keep runs of kind 'evaluation'. Only run
    events and mass states belong to a run (``Decision.run_id``); the rest is the session's.
    """

    def __init__(self, bench_id: str, record_evaluations: bool):
        self.bench_id = bench_id
        self.record_evaluations = record_evaluations
        self.timelines: dict[tuple, RunTimeline] = {}
        self.sources: dict[bytes, bool] = {}  # source -> of this bench (True) or another

    def _learn(self, source: bytes, bench: str):
        """Learn a source's bench from a payload it tagged (once ours, a source stays)."""
        self.sources[source] = self.sources.get(source, False) or bench == self.bench_id

    def timeline(self, namespace: str, source: bytes) -> RunTimeline:
        return self.timelines.setdefault((namespace, source), RunTimeline())

    def on_event(self, namespace: str, source: bytes, event: dict | None,
                 publish_ns: int) -> Decision:
        """Route a run event (None: unreadable JSON)."""
        if event is None or 'run_id' not in event:
            return Decision(Route.DROP, why='unreadable run event')
        bench = str(event.get('bench_id', ''))
        self._learn(source, bench)
        if bench != self.bench_id:
            return Decision(Route.DROP, why=f"run event of bench '{bench}'")
        timeline = self.timeline(namespace, source)
        timeline.add_event(event, publish_ns)
        run_id = str(event['run_id'])
        if timeline.kinds.get(run_id) == EVALUATION and not self.record_evaluations:
            return Decision(Route.DROP, run_id, 'evaluation run', event)
        return Decision(Route.WRITE, run_id, event=event)

    def on_tagged(self, source: bytes, payload: dict | None) -> Decision:
        """Progress or result JSON."""
        bench = str((payload or {}).get('bench_id', ''))
        self._learn(source, bench)
        if bench != self.bench_id:
            return Decision(Route.DROP, why=f"message of bench '{bench}'")
        return Decision(Route.WRITE)

    def on_untagged(self, source: bytes, settle: bool) -> Decision:
        """/clock or best_error: only from a source of this bench."""
        known = self.sources.get(source)
        if known is None and not settle:
            return Decision(Route.WAIT)
        if known is None:  # silent this long: not of this bench until it tags a payload
            self.sources[source] = False
            return Decision(Route.DROP, why='source that tagged nothing with this bench')
        if not known:
            return Decision(Route.DROP, why='source of another bench')
        return Decision(Route.WRITE)

    def on_state(self, namespace: str, source: bytes, publish_ns: int, sim_stamp_ns: int | None,
                 settle: bool) -> Decision:
        """Route a mass-state sample: inside one of its simulator's runs of this bench."""
        if self.sources.get(source) is False:
            return Decision(Route.DROP, why='source of another bench')
        timeline = self.timeline(namespace, source)
        certain, run_id = timeline.decide(publish_ns, sim_stamp_ns)
        if not certain:
            if not settle:
                return Decision(Route.WAIT)
            run_id = timeline.run_at(publish_ns)
        if run_id is None and source not in self.sources:
            self.sources[source] = False  # never said which bench: not this one, until it does
            return Decision(Route.DROP, why='source that tagged nothing with this bench')
        if run_id is None:
            return Decision(Route.DROP, why='outside every run of this bench')
        if timeline.kinds.get(run_id) == EVALUATION and not self.record_evaluations:
            return Decision(Route.DROP, run_id, 'evaluation run')
        return Decision(Route.WRITE, run_id)

    def route(self, role: Role, namespace: str, source: bytes, publish_ns: int,
              sim_stamp_ns: int | None = None, payload: dict | None = None,
              settle: bool = False) -> Decision:
        """Decide for one message of a role (payload: the JSON of events and tagged)."""
        if role is Role.EVENT:
            return self.on_event(namespace, source, payload, publish_ns)
        if role is Role.TAGGED:
            return self.on_tagged(source, payload)
        if role is Role.UNTAGGED:
            return self.on_untagged(source, settle)
        return self.on_state(namespace, source, publish_ns, sim_stamp_ns, settle)
