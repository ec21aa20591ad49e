"""ACD (accident crash data): one measured frontal crash pulse, its CSV format and loaders.

CSV format (comma separated, UTF-8):
    # any comment
    # impact_speed_mps: 15.86          <- '# key: value' lines are metadata
    # test_mass_kg: 1719
    time_s,accel_g,deformation_m        <- accel_mps2 or accel_g; deformation_m optional
    -0.0010,0.01,0.0
    0.0000,-0.02,0.0
    ...
t = 0 at first contact, strictly increasing; pre-trigger rows (t < 0) are allowed, and each
channel is taken as zeroed on their mean (SAE J211; ``fitting.objective`` zeroes a model whose
contact came before t = 0 on the same rows). Acceleration
is the vehicle body's longitudinal one with SAE sign (negative while decelerating); accel_g is
converted with mkm_ros.units.G0. Deformation (crush) is positive.
Optional signal columns: barrier_force_N (the barrier's force on the car, SAE X of the car:
NEGATIVE while it pushes the car rearwards; a positive peak is a sign error) and
engine_accel_mps2 (engine longitudinal acceleration, SAE sign). In these two columns 'nan'
marks samples without valid data (a channel that stopped early). Optional metadata:
accel_cfc, barrier_force_cfc, engine_accel_cfc (CFC class each channel was filtered with).
"""
import dataclasses
import os
import tempfile
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mkm_ros.data.signal import Signal
from mkm_ros.errors import InputError
from mkm_ros.files import DATA_LIMIT, read_text
from mkm_ros.signals.cfc import CFC_CLASSES
from mkm_ros.units import G0

MIN_CONTACT_SAMPLES = 50
TIME, ACCEL_MPS2, ACCEL_G, DEFORMATION = 'time_s', 'accel_mps2', 'accel_g', 'deformation_m'
BARRIER_FORCE, ENGINE_ACCEL = 'barrier_force_N', 'engine_accel_mps2'
SIGNAL_COLUMNS = (BARRIER_FORCE, ENGINE_ACCEL)  # optional; 'nan' = no valid data there
KNOWN_COLUMNS = (TIME, ACCEL_MPS2, ACCEL_G, DEFORMATION) + SIGNAL_COLUMNS
SPEED_KEY, MASS_KEY = 'impact_speed_mps', 'test_mass_kg'
# Physical ranges of a vehicle crash test, checked at the edge: nothing outside them is a car
# (the config's scenario.v0_mps has the same 100 m/s ceiling).
MIN_SPEED_MPS, MAX_SPEED_MPS = 0.1, 100.0
MIN_MASS_KG, MAX_MASS_KG = 10.0, 1.0e5
MAX_ACCEL_G = 1000.0
TAIL_S = 0.005  # the end of a record: its last 5 ms
TRUNCATED_FRACTION = 0.1  # a tail still above 10 % of the peak: cut mid-pulse


class TruncatedRecordWarning(UserWarning):
    """The record ends before the pulse has returned near zero."""


@dataclass
class AcdData:
    """A measured crash pulse on one time grid.

    t_s [s] (t = 0 at first contact), accel_mps2 [m/s²] body longitudinal acceleration (SAE:
    negative while decelerating), deformation_m [m] crush (positive) or None, impact_speed_mps
    [m/s] (> 0), test_mass_kg [kg] or None, metadata (strings, as read), source (file path or a
    description, used to name the data in error messages).
    Optional signals on the same grid (NaN where the channel has no valid data):
    barrier_force_N [N] the barrier's force on the car (SAE X of the car: negative while it
    pushes the car rearwards), engine_accel_mps2 [m/s²] (SAE sign). channels: the individual
    channels behind them (``Signal``: every body accelerometer, primary and redundant, the
    engine accelerometers, the barrier sum), when the reader has them.
    """

    t_s: np.ndarray
    accel_mps2: np.ndarray
    deformation_m: np.ndarray | None
    impact_speed_mps: float
    test_mass_kg: float | None = None
    metadata: dict[str, str] = field(default_factory=dict)
    source: str = '<acd>'
    barrier_force_N: np.ndarray | None = None
    engine_accel_mps2: np.ndarray | None = None
    channels: tuple[Signal, ...] = ()

    def __post_init__(self):
        self.t_s = np.asarray(self.t_s, dtype=float)
        self.accel_mps2 = np.asarray(self.accel_mps2, dtype=float)
        shapes = {self.t_s.shape, self.accel_mps2.shape}
        for name in ('deformation_m', 'barrier_force_N', 'engine_accel_mps2'):
            if getattr(self, name) is not None:
                setattr(self, name, np.asarray(getattr(self, name), dtype=float))
                shapes.add(getattr(self, name).shape)
        shapes.update(a.shape for ch in self.channels for a in (ch.t_s, ch.values))
        if len(shapes) != 1 or self.t_s.ndim != 1:
            raise InputError(f'{self.source}: time, accel, deformation and the other signals '
                             f'must be 1-D arrays of one length, got shapes {sorted(shapes)}')
        self.channels = tuple(self.channels)

    def body_channels(self) -> list[Signal]:
        """Return the individual body accelerometers (primary and redundant) behind accel_mps2."""
        return [ch for ch in self.channels if ch.kind == 'body_accel']

    @property
    def redundant_body(self) -> list[Signal]:
        """Estimates of the same quantity as accel_mps2 from the redundant body sensors.

        accel_mps2 is the mean of the primary body channels (metadata 'channels'); the j-th
        estimate is the mean of the j-th redundant sensor at each primary's location, when
        every location has one (10146: 099 and 100 beside 093 and 094). Empty otherwise.
        """
        body = self.body_channels()
        used = {int(c) for c in self.metadata.get('channels', '').split(',') if c.strip()}
        primaries = [ch for ch in body if ch.channels[0] in used]
        spares = {p.location: [ch for ch in body if ch.status == 'R'
                               and ch.location == p.location] for p in primaries}
        out = []
        for j in range(min((len(v) for v in spares.values()), default=0)):
            group = [spares[p.location][j] for p in primaries]
            out.append(Signal('body_accel', self.t_s, np.mean([g.values for g in group], axis=0),
                              group[0].unit, group[0].cfc,
                              tuple(g.channels[0] for g in group),
                              ','.join(g.location for g in group), 'R',
                              'mean of ' + ', '.join(g.description for g in group)))
        return out

    @property
    def dt_s(self) -> float:
        """Sample period [s] (median step, robust to rounding in text files)."""
        return float(np.median(np.diff(self.t_s)))

    def _select(self, keep: np.ndarray) -> 'AcdData':
        def part(values):
            return None if values is None else values[keep]
        return dataclasses.replace(
            self, t_s=self.t_s[keep], accel_mps2=self.accel_mps2[keep],
            deformation_m=part(self.deformation_m), barrier_force_N=part(self.barrier_force_N),
            engine_accel_mps2=part(self.engine_accel_mps2),
            channels=tuple(ch.select(keep) for ch in self.channels), metadata=dict(self.metadata))

    def window(self, t_end_s: float) -> 'AcdData':
        """Return the samples with t <= t_end_s [s] (pre-trigger samples kept)."""
        return self._select(self.t_s <= t_end_s)

    def contact(self) -> 'AcdData':
        """Return the samples with t >= 0 (from first contact on)."""
        return self._select(self.t_s >= 0.0)

    def validate(self) -> 'AcdData':
        """Check the pulse is usable; raise InputError naming `source` otherwise. Returns self."""
        name = self.source
        for label, values in ((TIME, self.t_s), ('acceleration', self.accel_mps2),
                              (DEFORMATION, self.deformation_m)):
            if values is not None and not np.all(np.isfinite(values)):
                bad = int(np.flatnonzero(~np.isfinite(values))[0])
                raise InputError(f'{name}: {label} sample {bad} is {values[bad]} (not finite)')
        steps = np.diff(self.t_s)
        if np.any(steps <= 0.0):
            bad = int(np.flatnonzero(steps <= 0.0)[0]) + 1
            raise InputError(f'{name}: time is not strictly increasing at sample {bad} '
                             f'(t = {self.t_s[bad]!r} s after {self.t_s[bad - 1]!r} s)')
        _check_speed_mass(name, self.impact_speed_mps, self.test_mass_kg)
        peak = float(np.max(np.abs(self.accel_mps2), initial=0.0))
        if peak > MAX_ACCEL_G * G0:
            raise InputError(f'{name}: acceleration reaches {peak / G0:.3g} g, beyond the '
                             f'{MAX_ACCEL_G:g} g of any vehicle crash (a unit mistake?)')
        after = self.t_s >= 0.0
        n_after = int(np.count_nonzero(after))
        if n_after < MIN_CONTACT_SAMPLES:
            raise InputError(f'{name}: only {n_after} samples at t >= 0 '
                             f'(need at least {MIN_CONTACT_SAMPLES})')
        dv = np.trapezoid(self.accel_mps2[after], self.t_s[after])
        if dv > 0.0:
            raise InputError(f'{name}: accel looks like the wrong sign (SAE: negative while '
                             f'decelerating): it integrates to +{dv:.3g} m/s over t >= 0')
        if self.deformation_m is not None:
            d = self.deformation_m[after]
            if -d.min() > d.max():
                raise InputError(f'{name}: {DEFORMATION} is mostly negative (largest value '
                                 f'{d.max():.3g} m, smallest {d.min():.3g} m); crush is positive')
        self._validate_signals()
        _warn_if_truncated(name, self.t_s[after], self.accel_mps2[after])
        return self

    def _validate_signals(self) -> None:
        """Check the optional signals: NaN marks no valid data, inf is an error.

        The barrier force must push the car rearwards (negative peak in SAE X of the car).
        """
        for label, values in ((BARRIER_FORCE, self.barrier_force_N),
                              (ENGINE_ACCEL, self.engine_accel_mps2)):
            if values is None:
                continue
            if np.isinf(values).any():
                bad = int(np.flatnonzero(np.isinf(values))[0])
                raise InputError(f'{self.source}: {label} sample {bad} is {values[bad]} '
                                 '(not finite)')
        force = self.barrier_force_N
        if force is not None and np.isfinite(force).any():
            peak = force[np.nanargmax(np.abs(force))]
            if peak > 0.0:
                raise InputError(f'{self.source}: {BARRIER_FORCE} peaks at +{peak:.4g} N: the '
                                 'barrier pushes the car rearwards, which is negative in SAE X '
                                 'of the car (flip the sign of the column)')


def _warn_if_truncated(name: str, t: np.ndarray, a: np.ndarray) -> None:
    """Warn (TruncatedRecordWarning) when the record looks cut mid-pulse.

    That is when the last TAIL_S of the pulse averages more than TRUNCATED_FRACTION of its
    peak |a|.
    """
    peak = float(np.max(np.abs(a)))
    tail = np.abs(a[t >= t[-1] - TAIL_S])
    if tail.size < 3:
        tail = np.abs(a[-3:])
    level = float(np.mean(tail))
    if peak > 0.0 and level > TRUNCATED_FRACTION * peak:
        warnings.warn(f'{name}: the record ends at {t[-1] * 1e3:.4g} ms with the acceleration '
                      f'still at {100 * level / peak:.0f} % of its peak ({level:.3g} m/s²): cut '
                      'mid-pulse? The fit sees only the recorded part', TruncatedRecordWarning,
                      stacklevel=3)


def _check_speed_mass(name: str, speed, mass) -> None:
    if speed is None:
        raise InputError(f"{name}: impact speed is missing (add a line '# {SPEED_KEY}: <m/s>')")
    if not (np.isfinite(speed) and speed > 0.0):
        raise InputError(f'{name}: {SPEED_KEY} must be a positive number, got {speed!r}')
    if speed < MIN_SPEED_MPS:
        raise InputError(f'{name}: {SPEED_KEY} {speed:.6g} m/s is below the {MIN_SPEED_MPS:g} m/s '
                         'of any impact')
    if speed > MAX_SPEED_MPS:
        hint = (f' (km/h given as m/s? {speed:.6g} km/h = {speed / 3.6:.4g} m/s)'
                if speed / 3.6 <= MAX_SPEED_MPS else '')
        raise InputError(f'{name}: {SPEED_KEY} {speed:.6g} m/s is above the '
                         f'{MAX_SPEED_MPS:g} m/s of a vehicle crash test{hint}')
    if mass is not None and not (np.isfinite(mass) and mass > 0.0):
        raise InputError(f'{name}: {MASS_KEY} must be a positive number, got {mass!r}')
    if mass is not None and not MIN_MASS_KG <= mass <= MAX_MASS_KG:
        raise InputError(f'{name}: {MASS_KEY} {mass:.6g} kg is outside {MIN_MASS_KG:g} kg to '
                         f'{MAX_MASS_KG / 1e3:g} t, the range of a vehicle (tonnes or grams '
                         'given as kg?)')


def _metadata_float(name: str, metadata: dict[str, str], key: str) -> float | None:
    if key not in metadata:
        return None
    try:
        return float(metadata[key])
    except ValueError:
        raise InputError(f'{name}: metadata {key} {metadata[key]!r} is not a number') from None


CFC_KEYS = ('accel_cfc', 'barrier_force_cfc', 'engine_accel_cfc', 'deformation_cfc')


def _check_cfc(name: str, metadata: dict[str, str]) -> None:
    """Check that each channel's CFC class in the metadata is one of SAE J211's.

    The class sets the model's filter: a value that is none of them is refused.
    """
    for key in CFC_KEYS:
        if key not in metadata:
            continue
        try:
            ok = float(metadata[key]) in CFC_CLASSES
        except ValueError:
            ok = False
        if not ok:
            raise InputError(f'{name}: metadata {key} {metadata[key]!r} is not a CFC class of '
                             f'SAE J211 ({", ".join(map(str, CFC_CLASSES))})')


def _lines(name: str, text: str):
    """Split the file: ({metadata key: value}, header, its line, data rows, their lines).

    A key the reader uses (speed, mass, CFC classes) given twice is an InputError: which of
    the two holds cannot be told.
    """
    metadata: dict[str, str] = {}
    seen: dict[str, int] = {}
    header, header_line, rows, line_numbers = None, 0, [], []
    for number, raw in enumerate(text.splitlines(), start=1):
        line = raw.strip()
        if not line:
            continue
        if line.startswith('#'):
            key, colon, value = line[1:].partition(':')
            key = key.strip()
            if colon and key and ' ' not in key:
                if key in seen and key in (SPEED_KEY, MASS_KEY) + CFC_KEYS:
                    raise InputError(f'{name}: line {number}: metadata {key} given again '
                                     f'(first on line {seen[key]}): keep one')
                metadata[key], seen[key] = value.strip(), number
            continue
        if header is None:
            header, header_line = [c.strip() for c in line.split(',')], number
        else:
            rows.append(line)
            line_numbers.append(number)
    return metadata, header, header_line, rows, line_numbers


def read_acd_csv(path) -> AcdData:
    """Read and validate an ACD CSV file (format in the module docstring)."""
    name = str(path)
    text = read_text(path, 'crash data', DATA_LIMIT)  # a UTF-8 byte-order mark is dropped
    metadata, header, header_line, rows, line_numbers = _lines(name, text)
    _check_cfc(name, metadata)
    if header is None:
        raise InputError(f'{name}: file is empty (no header row, expected '
                         f'{TIME},{ACCEL_MPS2} or {TIME},{ACCEL_G})')
    columns = _check_header(name, header, header_line)
    if not rows:
        raise InputError(f'{name}: no data rows after the header on line {header_line}')
    table = _parse_rows(name, rows, line_numbers, header)

    for j, column in enumerate(header):  # name the line of the first NaN/inf
        values = table[:, j]
        bad = np.flatnonzero(np.isinf(values) if column in SIGNAL_COLUMNS
                             else ~np.isfinite(values))
        if bad.size:
            raise InputError(f"{name}: line {line_numbers[bad[0]]}, column '{column}': "
                             f'{table[bad[0], j]} is not a finite number')
    t = table[:, columns[TIME]]
    steps = np.diff(t)
    if np.any(steps <= 0.0):
        bad = int(np.flatnonzero(steps <= 0.0)[0]) + 1
        raise InputError(f"{name}: column '{TIME}' is not strictly increasing at line "
                         f'{line_numbers[bad]} ({float(t[bad])} after {float(t[bad - 1])})')
    if ACCEL_G in columns:
        accel = table[:, columns[ACCEL_G]] * G0
    else:
        accel = table[:, columns[ACCEL_MPS2]]
    deformation = table[:, columns[DEFORMATION]] if DEFORMATION in columns else None
    force, engine = (table[:, columns[c]] if c in columns else None for c in SIGNAL_COLUMNS)

    speed = _metadata_float(name, metadata, SPEED_KEY)
    mass = _metadata_float(name, metadata, MASS_KEY)
    _check_speed_mass(name, speed, mass)
    return AcdData(t, accel, deformation, speed, mass, metadata, name, force, engine).validate()


def _check_header(name: str, header: list[str], line: int) -> dict[str, int]:
    found = ', '.join(header)
    try:
        float(header[0])
    except ValueError:
        pass
    else:
        raise InputError(f'{name}: line {line}: expected a header row ({TIME},{ACCEL_MPS2} or '
                         f'{TIME},{ACCEL_G}), found numbers')
    for column in header:
        if column not in KNOWN_COLUMNS:
            raise InputError(f"{name}: line {line}: unknown column '{column}' (known: "
                             f'{", ".join(KNOWN_COLUMNS)})')
    if len(set(header)) != len(header):
        raise InputError(f'{name}: line {line}: a column appears twice ({found})')
    if TIME not in header:
        raise InputError(f"{name}: line {line}: missing column '{TIME}' (found: {found})")
    if (ACCEL_MPS2 in header) == (ACCEL_G in header):
        raise InputError(f"{name}: line {line}: needs exactly one of the columns "
                         f"'{ACCEL_MPS2}' or '{ACCEL_G}' (found: {found})")
    return {column: j for j, column in enumerate(header)}


def _parse_rows(name: str, rows: list[str], line_numbers: list[int],
                header: list[str]) -> np.ndarray:
    try:  # fast path: the whole table at once
        table = np.loadtxt(rows, delimiter=',', ndmin=2, dtype=float)
        if table.shape[1] == len(header):
            return table
    except ValueError:
        pass
    for number, row in zip(line_numbers, rows):  # slow path, only to name the bad cell
        cells = row.split(',')
        if len(cells) != len(header):
            raise InputError(f'{name}: line {number} has {len(cells)} fields, the header '
                             f'has {len(header)}')
        for column, cell in zip(header, cells):
            try:
                float(cell)
            except ValueError:
                raise InputError(f"{name}: line {number}, column '{column}': "
                                 f'{cell.strip()!r} is not a number') from None
    raise InputError(f'{name}: cannot parse the data rows')


def write_acd_csv(path, acd: AcdData) -> None:
    """Write acd as an ACD CSV (accel in m/s², full float precision), atomically.

    The file appears complete or not at all: it is written to a temporary file in the same
    folder, then renamed over path.
    """
    path = Path(path)
    meta = {SPEED_KEY: repr(float(acd.impact_speed_mps))}
    if acd.test_mass_kg is not None:
        meta[MASS_KEY] = repr(float(acd.test_mass_kg))
    for key, value in acd.metadata.items():
        key = '_'.join(str(key).replace(':', ' ').split())  # keys stay one word, no colon
        if key and key not in (SPEED_KEY, MASS_KEY):
            meta[key] = ' '.join(str(value).split())  # one line per entry
    columns = [acd.t_s, acd.accel_mps2]
    header = [TIME, ACCEL_MPS2]
    for column, values in ((DEFORMATION, acd.deformation_m), (BARRIER_FORCE, acd.barrier_force_N),
                           (ENGINE_ACCEL, acd.engine_accel_mps2)):
        if values is not None:
            columns.append(values)
            header.append(column)
    lines = ['# ACD crash pulse written by mkm_ros (SAE sign: accel < 0 while decelerating)']
    lines += [f'# {key}: {value}' for key, value in meta.items()]
    lines.append(','.join(header))
    lines += [','.join(map(repr, row)) for row in np.column_stack(columns).tolist()]

    try:
        fd, tmp = tempfile.mkstemp(prefix=path.name + '.', suffix='.tmp', dir=path.parent)
    except OSError as err:
        raise InputError(f'{path}: cannot write ({err.strerror})') from None
    try:
        with os.fdopen(fd, 'w', encoding='utf-8', newline='\n') as out:
            out.write('\n'.join(lines) + '\n')
            out.flush()
            os.fsync(out.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
