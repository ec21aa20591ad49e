"""Simulator runs rebuilt from a recording: each run's events and its mass-state samples."""
import json
import os
from dataclasses import dataclass

import numpy as np

from mkm_ros.errors import InputError
from mkm_ros.units import EFFORT_UNIT
from mkm_ros.logging.decode import JOINT_STATE, STRING, Decoder, stamp_ns
from mkm_ros.logging.reader import iter_recorded, read_schemas, read_topics
from mkm_ros.logging.timeline import RunTimeline


@dataclass(frozen=True)
class RecordedRun:
    """One simulator run rebuilt from a recording (also readable as ``run['x']``).

    t_s [s]: header stamps minus the start event's stamp_s (t = 0 at the run start, first
    contact); x [m], v [m/s], effort: (T, N) positions, velocities and JointState efforts (N,
    or m/s² in recordings from before the effort was a force: units.EFFORT_UNIT) of masses
    ``names`` (m1 rear body .. mN front), SAE X forward, as recorded (not checked for NaN);
    ``a`` the accelerations (m/s², the efforts over the run event's masses_kg; an InputError
    for this run alone when the event does not allow that). start/end: the RunEvent JSON
    dicts (end None if the recording stopped before the run ended). bench_id: the start
    event's ('' if absent); namespace: the simulator's ('/simulator'); where: the file and
    topic, for messages.
    """

    run_id: str
    kind: str
    bench_id: str
    namespace: str
    parameters: dict
    t_s: np.ndarray
    x: np.ndarray
    v: np.ndarray
    effort: np.ndarray
    names: list[str]
    start: dict
    end: dict | None
    where: str = ''

    def __getitem__(self, key):
        return getattr(self, key)

    @property
    def a(self) -> np.ndarray:
        """Accelerations (T, N), m/s²: the efforts over the masses (units.EFFORT_UNIT)."""
        return _accel(self.effort, self.start, self.where)


def _stack(rows: list[np.ndarray], n: int, what: str, where: str) -> np.ndarray:
    if any(np.shape(r) != (n,) for r in rows):
        raise InputError(f'{where}: {what} length differs from the {n} joint names')
    return np.vstack(rows).astype(float) if rows else np.zeros((0, n))


def _accel(effort: np.ndarray, start: dict, where: str) -> np.ndarray:
    """Return the accelerations (m/s²) of a run's recorded efforts (see EFFORT_UNIT)."""
    unit = start.get('effort_unit')
    if unit is None or not effort.size:
        return effort  # recorded before the effort became a force: it is the acceleration
    given = start.get('masses_kg')
    try:
        masses = np.asarray(given if given is not None else [], float)
    except (TypeError, ValueError):
        masses = np.array([np.nan])
    if (unit != EFFORT_UNIT or masses.shape != (effort.shape[1],)
            or not np.all(np.isfinite(masses) & (masses > 0))):
        raise InputError(f'{where}: effort_unit {unit!r} with masses_kg {given!r}: expected '
                         f'{EFFORT_UNIT!r} and one finite positive mass per joint')
    return effort / masses


def _run_topics(path: str, simulator_ns: str | None) -> list[str]:
    """Return the ``<ns>/run_event`` (String) and ``<ns>/mass_states`` (JointState) topics."""
    prefix = '/' + simulator_ns.strip('/') + '/' if simulator_ns else None
    return sorted(t for t, info in read_topics(path).items()
                  if ((t.endswith('/run_event') and info.type_name == STRING)
                      or (t.endswith('/mass_states') and info.type_name == JOINT_STATE))
                  and (prefix is None or t.startswith(prefix)))


def _items(path: str, topics: list[str]) -> list[tuple]:
    """(publish ns, order, namespace, 'event'|'state', payload) of every run message."""
    decoder, items = Decoder(read_schemas(path)), []
    for m in iter_recorded(path, topics) if topics else ():
        ns, leaf = m.topic.rsplit('/', 1)
        t = m.publish_time_ns or m.log_time_ns
        try:
            if leaf == 'run_event':
                event = json.loads(decoder.decode(STRING, m.data).data)
                if not isinstance(event, dict) or 'run_id' not in event:
                    raise ValueError('no run_id')
                items.append((t, 0 if event.get('event') == 'start' else 2, ns, 'event', event))
            else:
                items.append((t, 1, ns, 'state', decoder.decode(JOINT_STATE, m.data)))
        except ValueError as err:
            raise InputError(f'{path}: {m.topic}: undecodable message at log time '
                             f'{m.log_time_ns} ns ({err})') from err
    items.sort(key=lambda i: (i[0], i[1]))
    return items


def _assemble(path: str, ns: str, run_id: str, r: dict) -> RecordedRun:
    states = r['states']
    names = list(states[0].name) if states else []
    where = f'{path}: {ns}/mass_states run {run_id}'
    start = r['start']
    t0 = float(start.get('stamp_s') or 0.0)
    return RecordedRun(
        run_id=run_id, kind=str(start.get('kind', '')), bench_id=str(start.get('bench_id', '')),
        namespace=ns, parameters=dict(start.get('parameters') or {}),
        t_s=np.array([stamp_ns(s.header.stamp) for s in states], dtype=float) * 1e-9 - t0,
        x=_stack([s.position for s in states], len(names), 'position', where),
        v=_stack([s.velocity for s in states], len(names), 'velocity', where),
        effort=_stack([s.effort for s in states], len(names), 'effort', where),
        names=names, start=start, end=r['end'], where=where)


def read_runs(path, simulator_ns: str | None = None,
              bench_id: str | None = None) -> list[RecordedRun]:
    """Rebuild the runs of a finished file from each simulator's run events and states.

    Topics are matched by name (``<ns>/run_event`` std_msgs/String, ``<ns>/mass_states``
    sensor_msgs/JointState); ``simulator_ns`` limits them to one namespace (e.g. 'simulator'),
    ``bench_id`` to the runs of one bench. Samples are assigned to runs by publish time
    (RunTimeline, per namespace). Runs come in start order.
    """
    path = os.fspath(path)
    timelines: dict[str, RunTimeline] = {}
    runs: dict[tuple[str, str], dict] = {}
    for t, _, ns, what, payload in _items(path, _run_topics(path, simulator_ns)):
        timeline = timelines.setdefault(ns, RunTimeline())
        if what == 'event':
            timeline.add_event(payload, t)
            key = (ns, str(payload['run_id']))
            if payload.get('event') == 'start':
                runs[key] = {'start': payload, 'end': None, 'states': []}
            elif key in runs:
                runs[key]['end'] = payload
        else:
            run_id = timeline.run_at(t)
            if run_id is not None and (ns, run_id) in runs:
                runs[(ns, run_id)]['states'].append(payload)
    out = [_assemble(path, ns, run_id, r) for (ns, run_id), r in runs.items()]
    return [r for r in out if bench_id is None or r.bench_id == bench_id]
