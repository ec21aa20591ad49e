"""NHTSA "EV5 ASCII X-Y" reader: the `<test>.EV5` header plus `<test>.NNN` channel files.

The header is plain text: `#` comment lines, then sections opened by `----- NAME -----`
(EV5, TEST, VEHICLE, BARRIER, OCCUPANT, RESTRAINT, INSTRUMENTATION, END) whose rows are
pipe-separated fields. Field positions used here (0-based; names from the NHTSA Test Reference
Guide, positions checked on test 10146):
  TEST:            1 title, 3 test date, 7 test type, 8 configuration, 14 closing speed [km/h],
                   18 total number of curves.
  VEHICLE:         0 vehicle number (1 = the test vehicle), 10 test weight [kg], 11 curb weight
                   [kg], 41 vehicle speed [km/h], 47..52 static crush profile C1..C6 [mm].
  INSTRUMENTATION: 0 vehicle number (0 = barrier), 1 curve number = channel file extension
                   (3 digits, zero-padded), 2 sensor type (AC accelerometer, LC load cell, ...),
                   3 occupant location, 4 sensor attachment (e.g. FLLR), 5 axis (XG global,
                   XL local, ...), 6 X unit (SEC), 7 Y unit (G'S, NWT, NWM, MM, DPS),
                   13 initial velocity [km/h], 14/15 first/last point, 16 time step [µs],
                   17 data status (AM as measured, CF, NO not installed), 18 channel status
                   (P primary, R redundant), 19 (last) description.
A channel file holds two TAB-separated columns: time [s] and value [Y unit], raw (unfiltered),
t = 0 at first contact, SAE axes (X forward: body deceleration is negative).
"""
import io
import math
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mkm_ros.data import ev5_signals as sig
from mkm_ros.data.acd import AcdData
from mkm_ros.errors import InputError
from mkm_ros.files import DATA_LIMIT, read_text
from mkm_ros.signals.cfc import cfc_filter, integrate_pulse, remove_bias
from mkm_ros.units import G0, KMH

# SI factor per EV5 Y unit
UNIT_SCALE = {"G'S": G0, 'NWT': 1.0, 'NWM': 1.0, 'MM': 1.0e-3, 'DPS': np.pi / 180.0}
BODY_LOCATIONS = ('FLLR', 'FLRR')  # rear seat crossmember (floor), left / right
BODY_DESCRIPTION = 'REAR SEAT CROSSMEMBER'
ACCEL_CFC, CRUSH_CFC = 60, 180  # J211 practice (domain notes)


@dataclass
class Ev5Channel:
    """One INSTRUMENTATION row: a recorded curve and where its file is."""

    curve: int
    vehicle: int  # 0 = barrier, 1 = test vehicle
    sensor: str  # AC accelerometer, LC load cell, DS displacement, AV angular velocity
    location: str  # sensor attachment code, e.g. FLLR
    axis: str  # e.g. XG (global X, forward)
    unit: str  # EV5 Y unit, e.g. G'S
    status: str  # P primary, R redundant
    data_status: str  # AM as measured, NO not installed, ...
    description: str
    path: Path
    exists: bool
    record_s: tuple[float, float] | None = None  # valid record (first, last point), s


@dataclass
class Ev5Test:
    """An EV5 test header.

    Speeds in m/s, masses in kg, static crush profile C1..C6 in m (None where the header leaves
    a field blank).
    """

    path: Path
    test_number: str
    title: str
    impact_speed_mps: float
    test_mass_kg: float
    curb_mass_kg: float | None
    crush_profile_m: np.ndarray | None
    channels: list[Ev5Channel]
    sections: dict[str, list[list[str]]] = field(repr=False, default_factory=dict)

    def channel(self, curve: int) -> Ev5Channel:
        for ch in self.channels:
            if ch.curve == curve:
                return ch
        raise InputError(f'{self.path}: no curve {curve} in the INSTRUMENTATION section')

    def load(self, curve: int) -> tuple[np.ndarray, np.ndarray]:
        """(t_s [s], values in SI) of one curve: G'S -> m/s² (G0), NWT -> N, MM -> m."""
        ch = self.channel(curve)
        if ch.unit not in UNIT_SCALE:
            raise InputError(f"{ch.path}: unit '{ch.unit}' of curve {curve} is not supported "
                             f'({", ".join(UNIT_SCALE)})')
        if not ch.path.exists():
            raise InputError(f'{ch.path}: channel file of curve {curve} not found')
        text = read_text(ch.path, f'channel file of curve {curve}', DATA_LIMIT, 'latin-1')
        try:
            table = np.loadtxt(io.StringIO(text), dtype=float, ndmin=2)
        except ValueError:
            raise InputError(f'{ch.path}: not a two-column numeric table') from None
        if table.shape[0] < 3 or table.shape[1] != 2:
            raise InputError(f'{ch.path}: expected rows of 2 TAB-separated columns (time, '
                             f'value), got shape {table.shape}')
        if not np.all(np.isfinite(table)):
            row = int(np.flatnonzero(~np.all(np.isfinite(table), axis=1))[0]) + 1
            raise InputError(f'{ch.path}: row {row} holds NaN or inf')
        t, y = table[:, 0], table[:, 1]
        if np.any(np.diff(t) <= 0.0):
            row = int(np.flatnonzero(np.diff(t) <= 0.0)[0]) + 2
            raise InputError(f'{ch.path}: time is not strictly increasing at row {row}')
        return t, y * UNIT_SCALE[ch.unit]


def find_ev5(path) -> Path:
    """Return the .EV5 file at path, or the single one in the folder path."""
    path = Path(path)
    if path.is_dir():
        try:
            found = sorted(p for p in path.iterdir() if p.suffix.lower() == '.ev5')
        except OSError as exc:
            raise InputError(f'{path}: cannot list the folder ({exc.strerror})') from None
        if len(found) != 1:
            raise InputError(f'{path}: expected exactly one .EV5 file in the folder, '
                             f'found {len(found)}')
        return found[0]
    if not path.exists():
        raise InputError(f'{path}: file not found')
    return path


def _sections(path: Path, text: str) -> tuple[dict[str, list[list[str]]], list[str]]:
    sections: dict[str, list[list[str]]] = {}
    comments, current = [], None
    for line in text.splitlines():
        line = line.rstrip('\r\n')
        head = re.fullmatch(r'\s*-{3,}\s*(\w+)\s*-{3,}\s*', line)
        if head:
            current = sections.setdefault(head.group(1).upper(), [])
        elif line.startswith('#') and current is None:
            comments.append(line[1:].strip())
        elif line.strip() and current is not None:
            current.append(line.split('|'))
    for needed in ('TEST', 'VEHICLE', 'INSTRUMENTATION'):
        if not sections.get(needed):
            raise InputError(f'{path}: no {needed} section (not an EV5 header?)')
    return sections, comments


def _number(path: Path, section: str, row: list[str], index: int, what: str) -> float:
    try:
        return float(row[index])
    except (IndexError, ValueError):
        value = row[index] if index < len(row) else '<missing>'
        raise InputError(f'{path}: {section} field {index} ({what}) {value!r} '
                         'is not a number') from None


def _integer(path: Path, section: str, row: list[str], index: int, what: str,
             low: int, high: int) -> int:
    """Read a whole number in [low, high] (curve numbers name files: 1e300 or nan must not)."""
    value = _number(path, section, row, index, what)
    if not (math.isfinite(value) and value == int(value) and low <= value <= high):
        raise InputError(f'{path}: {section} field {index} ({what}) must be a whole number '
                         f'from {low} to {high}, got {value:g}')
    return int(value)


def _optional_number(row: list[str], index: int) -> float | None:
    """Read a descriptive field that some tests leave blank: None when absent."""
    try:
        value = float(row[index])
    except (IndexError, ValueError):
        return None
    return value if np.isfinite(value) else None


def _record(row: list[str]) -> tuple[float, float] | None:
    """Return the (first, last) valid time of a channel, s.

    From INSTRUMENTATION fields 14-16 (first and last point, time step in µs); None when the
    header leaves them blank.
    """
    first, last, step = (_optional_number(row, i) for i in (14, 15, 16))
    if first is None or last is None or step is None or step <= 0 or last < first:
        return None
    return first * step * 1e-6, last * step * 1e-6


def read_ev5(path) -> Ev5Test:
    """Parse an EV5 header (a .EV5 file or a folder holding one) and list its channels."""
    path = find_ev5(path)
    text = read_text(path, 'EV5 header', DATA_LIMIT, 'latin-1')
    sections, comments = _sections(path, text)

    test_row = sections['TEST'][0]
    vehicles = [r for r in sections['VEHICLE'] if r[0].strip() == '1'] or sections['VEHICLE']
    vehicle_row = vehicles[0]
    mass = _number(path, 'VEHICLE', vehicle_row, 10, 'test weight, kg')
    curb = _optional_number(vehicle_row, 11)
    speed_kmh = _number(path, 'VEHICLE', vehicle_row, 41, 'vehicle speed, km/h')
    if speed_kmh <= 0.0:  # vehicle speed not filled in: fall back to the closing speed
        speed_kmh = _number(path, 'TEST', test_row, 14, 'closing speed, km/h')
    if speed_kmh <= 0.0:
        raise InputError(f'{path}: impact speed {speed_kmh} km/h must be > 0')
    if mass <= 0.0:
        raise InputError(f'{path}: VEHICLE test weight {mass} kg must be > 0')
    profile = [_optional_number(vehicle_row, i) for i in range(47, 53)]
    crush = None if None in profile else np.array(profile) * 1.0e-3

    channels = []
    for row in sections['INSTRUMENTATION']:
        if len(row) < 20:
            raise InputError(f'{path}: INSTRUMENTATION row {"|".join(row)[:40]!r}... has '
                             f'{len(row)} fields, expected 20')
        curve = _integer(path, 'INSTRUMENTATION', row, 1, 'curve number', 1, 999)
        file = path.with_suffix(f'.{curve:03d}')
        channels.append(Ev5Channel(
            curve=curve, vehicle=_integer(path, 'INSTRUMENTATION', row, 0, 'vehicle', 0, 99),
            sensor=row[2].strip(), location=row[4].strip(), axis=row[5].strip(),
            unit=row[7].strip(), status=row[18].strip(), data_status=row[17].strip(),
            description=row[-1].strip(), path=file, exists=file.exists(),
            record_s=_record(row)))

    number = next((m.group(1) for c in comments
                   if (m := re.search(r'Test Number:\s*(\w+)', c))), path.stem.lstrip('vV'))
    return Ev5Test(path=path, test_number=number, title=test_row[1].strip(),
                   impact_speed_mps=speed_kmh * KMH, test_mass_kg=mass,
                   curb_mass_kg=curb if curb and curb > 0.0 else None, crush_profile_m=crush,
                   channels=channels, sections=sections)


def body_channels(test: Ev5Test) -> list[Ev5Channel]:
    """List the vehicle-structure X accelerometers at the rear seat crossmember.

    Those whose files exist: primaries first, then redundant ones; left before right within
    each.
    """
    found = [ch for ch in test.channels
             if ch.vehicle == 1 and ch.sensor == 'AC' and ch.axis.startswith('X')
             and (ch.location in BODY_LOCATIONS or BODY_DESCRIPTION in ch.description.upper())
             and ch.data_status != 'NO' and ch.exists]
    return sorted(found, key=lambda ch: (ch.status != 'P', 'RIGHT' in ch.description.upper(),
                                         ch.curve))


def _mean_of(test: Ev5Test, curves: list[int]) -> tuple[np.ndarray, np.ndarray]:
    """Average of bias-free (t < 0 mean removed) curves that share one time grid."""
    t_ref, total = None, None
    for curve in curves:
        t, y = test.load(curve)
        if t_ref is None:
            t_ref, total = t, np.zeros_like(y)
        elif t.shape != t_ref.shape or not np.allclose(t, t_ref, rtol=0.0, atol=1e-9):
            raise InputError(f'{test.channel(curve).path}: time grid differs from curve '
                             f'{curves[0]}, cannot combine them')
        total += remove_bias(t, y)
    return t_ref, total / len(curves)


def ev5_to_acd(test: Ev5Test) -> AcdData:
    """Read the vehicle pulse of an EV5 test as AcdData, with every other signal it carries.

    Acceleration: mean of the primary left/right rear-seat-crossmember X channels after bias
    removal, CFC 60 [m/s², SAE: negative while decelerating]. Deformation: the same mean at
    CFC 180 integrated twice from the impact speed (dynamic crush, positive) [m].
    barrier_force_N: the summed barrier Fx load cells, CFC 60 [N] (None, with a warning, when
    some are missing or not in newtons). engine_accel_mps2: mean of the engine X
    accelerometers where all are valid, CFC 60 [m/s²] (NaN after one of them ends).
    channels: every body accelerometer (primary and redundant), engine accelerometer and the
    barrier sum as ``Signal`` values (``data.ev5_signals``).
    """
    body = body_channels(test)
    chosen = [ch.curve for ch in body if ch.status == 'P'] or [ch.curve for ch in body[:1]]
    if not chosen:
        raise InputError(f'{test.path}: no rear-seat-crossmember X accelerometer of the '
                         'vehicle with an existing channel file')
    t, accel = _mean_of(test, chosen)
    dt = float(np.median(np.diff(t)))
    name = f'{test.path} curves {",".join(map(str, chosen))}'
    accel_60 = cfc_filter(accel, dt, ACCEL_CFC, name=name)
    crush = integrate_pulse(t, cfc_filter(accel, dt, CRUSH_CFC, name=name),
                            test.impact_speed_mps).crush_m
    engines = sig.engine_signals(test, t)
    barrier = sig.barrier_signal(test, t)
    channels = sig.body_signals(test, body, t) + engines + ([barrier] if barrier else [])
    metadata = {
        'impact_speed_mps': repr(test.impact_speed_mps), 'test_mass_kg': repr(test.test_mass_kg),
        'test_number': test.test_number, 'title': test.title, 'format': 'NHTSA EV5',
        'channels': ','.join(f'{c:03d}' for c in chosen),
        'accel_cfc': str(ACCEL_CFC), 'deformation_cfc': str(CRUSH_CFC),
    }
    if engines:
        metadata['engine_accel_cfc'] = str(sig.ACCEL_CFC)
        metadata['engine_channels'] = ','.join(f'{s.channels[0]:03d}' for s in engines)
    if barrier is not None:
        metadata['barrier_force_cfc'] = str(sig.BARRIER_CFC)
        metadata['barrier_channels'] = str(len(barrier.channels))
    return AcdData(t, accel_60, crush, test.impact_speed_mps, test.test_mass_kg, metadata,
                   str(test.path), None if barrier is None else barrier.values,
                   sig.engine_mean(engines), tuple(channels)).validate()
