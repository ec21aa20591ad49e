"""ACD CSV and NHTSA EV5 readers, on the real test 10146 and on deliberately broken files."""
import os
import re
import shutil
from pathlib import Path

import numpy as np
import pytest

from mkm_ros.data.acd import AcdData, TruncatedRecordWarning, read_acd_csv, write_acd_csv
from mkm_ros.data.ev5 import body_channels, ev5_to_acd, read_ev5
from mkm_ros.data.ev5_signals import DataWarning
from mkm_ros.data.load import bundled_acd_path, load_acd
from mkm_ros.errors import InputError
from mkm_ros.signals.cfc import cfc_filter, integrate_pulse, remove_bias
from mkm_ros.units import G0

SHARED = Path('/work/shared/data/nhtsa-v10146/v10146.EV5')
BUNDLED = bundled_acd_path()
needs_shared = pytest.mark.skipif(not SHARED.is_file(), reason='shared NHTSA data absent')
EV5_FILES = [pytest.param(SHARED, marks=needs_shared, id='shared'),
             pytest.param(BUNDLED, id='bundled')]


@pytest.fixture(scope='module')
def bundled_acd():
    return load_acd()


# --- EV5 on the real test -----------------------------------------------------------------

@pytest.mark.parametrize('path', EV5_FILES)
def test_ev5_header_and_channel_table(path):
    test = read_ev5(path)
    assert test.test_number == '10146'
    assert 'TOYOTA CAMRY' in test.title
    assert test.impact_speed_mps == pytest.approx(15.86, abs=0.005)
    assert test.test_mass_kg == 1719 and test.curb_mass_kg == 1514
    assert np.allclose(test.crush_profile_m, [0.380, 0.466, 0.511, 0.518, 0.489, 0.370])
    assert len(test.channels) == 634
    ch = test.channel(93)
    assert (ch.vehicle, ch.sensor, ch.location, ch.axis, ch.unit, ch.status) == \
        (1, 'AC', 'FLLR', 'XG', "G'S", 'P')
    assert ch.description == 'LEFT REAR SEAT CROSSMEMBER X' and ch.exists
    assert ch.path == path.with_suffix('.093')
    fx = test.channel(107)
    assert (fx.vehicle, fx.sensor, fx.unit, fx.description) == (0, 'LC', 'NWT', 'BARRIER K-01 Fx')
    assert fx.exists  # the bundled copy keeps the vehicle channels and the barrier Fx cells
    assert [c.curve for c in body_channels(test)] == [93, 94, 99, 100]


@pytest.mark.parametrize('path', EV5_FILES)
def test_ev5_channel_in_si_units(path):
    test = read_ev5(path)
    t, a = test.load(93)
    assert t.size == 3500
    assert t[0] == pytest.approx(-0.05) and t[-1] == pytest.approx(0.2999)
    assert np.allclose(np.diff(t), 1.0e-4, atol=1e-9)
    raw = np.loadtxt(path.with_suffix('.093'))
    assert np.allclose(a, raw[:, 1] * G0)  # G'S -> m/s²
    t96, _ = test.load(96)
    assert t96[-1] == pytest.approx(0.0669)  # bottom-of-engine channel stops at 67 ms


@pytest.mark.parametrize('path', EV5_FILES)
def test_figures_of_channel_093_match_source_md(path):
    t, a = read_ev5(path).load(93)
    a = remove_bias(t, a)
    a60 = cfc_filter(a, 1.0e-4, 60)
    assert a60.min() / G0 == pytest.approx(-45.4, abs=0.3)
    assert t[np.argmin(a60)] == pytest.approx(0.063, abs=0.001)
    v, crush = integrate_pulse(t, cfc_filter(a, 1.0e-4, 180), 15.86)
    assert crush.max() == pytest.approx(0.75, abs=0.01)
    assert t[np.argmax(v < 0)] == pytest.approx(0.074, abs=0.001)
    assert -v[np.searchsorted(t, 0.2)] == pytest.approx(2.1, abs=0.15)  # rebound


def test_ev5_to_acd_on_bundled_test(bundled_acd):
    acd = bundled_acd
    assert acd.source == str(BUNDLED)
    assert acd.metadata['channels'] == '093,094' and acd.metadata['test_number'] == '10146'
    assert acd.impact_speed_mps == pytest.approx(15.86, abs=0.005) and acd.test_mass_kg == 1719
    assert acd.t_s.size == 3500 and acd.dt_s == pytest.approx(1.0e-4)
    assert -46 * G0 < acd.accel_mps2.min() < -38 * G0  # between the left (-45) and right (-40)
    assert abs(acd.accel_mps2[acd.t_s < 0].mean()) < 0.05 * G0  # bias removed
    assert acd.deformation_m.max() == pytest.approx(0.745, abs=0.02)
    assert np.all(acd.deformation_m[acd.t_s < 0] == 0.0)
    v, _ = integrate_pulse(acd.t_s, acd.accel_mps2, acd.impact_speed_mps)
    assert -v[np.searchsorted(acd.t_s, 0.2)] == pytest.approx(2.1, abs=0.3)
    contact = acd.contact()
    assert contact.t_s[0] == 0.0 and contact.t_s.size == 3000
    short = acd.window(0.15)
    assert short.t_s[-1] == pytest.approx(0.15) and short.deformation_m.size == short.t_s.size


def test_bundled_load_is_the_same_via_folder():
    # its time (174 load-cell files) is printed by benchmarks/bench_fit.py, not asserted here
    acd = load_acd()
    via_folder = load_acd(BUNDLED.parent)
    assert np.array_equal(acd.accel_mps2, via_folder.accel_mps2)
    assert np.array_equal(acd.barrier_force_N, via_folder.barrier_force_N)


def test_barrier_force_matches_vehicle_momentum(bundled_acd):
    acd = bundled_acd
    force = acd.barrier_force_N
    assert acd.metadata['barrier_channels'] == '174' and acd.metadata['barrier_force_cfc'] == '60'
    peak = np.argmin(force)  # compressive = pushes the car back = negative
    assert -force[peak] == pytest.approx(678e3, rel=0.02)
    assert acd.t_s[peak] == pytest.approx(0.035, abs=0.003)
    after = acd.t_s >= 0
    impulse = np.trapezoid(force[after], acd.t_s[after])
    v, _ = integrate_pulse(acd.t_s, acd.accel_mps2, acd.impact_speed_mps)
    momentum_change = acd.test_mass_kg * (v[-1] - acd.impact_speed_mps)
    assert impulse == pytest.approx(momentum_change, rel=0.10)
    assert impulse == pytest.approx(-32e3, rel=0.05)
    [summed] = [ch for ch in acd.channels if ch.kind == 'barrier_force']
    assert len(summed.channels) == 174 and summed.unit == 'N' and summed.cfc == 60
    assert summed.channels[:2] == (107, 110)


def test_every_body_and_engine_channel_with_its_description(bundled_acd):
    acd = bundled_acd
    body = acd.body_channels()
    assert [(c.channels, c.status, c.location) for c in body] == [
        ((93,), 'P', 'FLLR'), ((94,), 'P', 'FLRR'), ((99,), 'R', 'FLLR'), ((100,), 'R', 'FLRR')]
    assert all(c.unit == 'm/s²' and c.cfc == 60 and c.valid.all() for c in body)
    assert np.allclose((body[0].values + body[1].values) / 2, acd.accel_mps2)
    # SOURCE.md: 093 vs 099 (co-located) differ by 9.1 m/s² RMS over 0-0.3 s, 094 vs 100 by 3.9
    after = acd.t_s >= 0
    rms = [np.sqrt(np.mean((a.values[after] - b.values[after]) ** 2))
           for a, b in ((body[0], body[2]), (body[1], body[3]))]
    assert rms == pytest.approx([9.1, 3.9], abs=0.3)
    [spare] = acd.redundant_body
    assert spare.label == 'curves 099,100' and spare.status == 'R'
    assert np.allclose(spare.values, (body[2].values + body[3].values) / 2)
    top, bottom = [c for c in acd.channels if c.kind == 'engine_accel']
    assert top.description == 'TOP OF ENGINE X' and top.valid.all()
    assert bottom.channels == (96,) and 'No valid data after 67ms' in bottom.description
    last = acd.t_s[bottom.valid][-1]
    assert last == pytest.approx(0.0669)  # the invalid tail is NaN, not zeros or garbage
    assert np.isnan(acd.engine_accel_mps2[acd.t_s > last]).all()
    assert np.allclose(acd.engine_accel_mps2[bottom.valid],
                       (top.values + bottom.values)[bottom.valid] / 2)
    assert acd.metadata['engine_channels'] == '095,096'


def _copy_test(tmp_path, curves):
    for p in [BUNDLED] + [BUNDLED.with_suffix(f'.{c:03d}') for c in curves]:
        shutil.copy(p, tmp_path)
    return tmp_path / BUNDLED.name


def test_barrier_force_partial_or_other_unit_is_warned_and_left_out(tmp_path):
    folder = tmp_path / 'partial'
    folder.mkdir()
    path = _copy_test(folder, [93, 94, 107, 110])
    with pytest.warns(DataWarning, match=r'172 of 174 barrier Fx channel files are missing '
                                         r'\(curves 113, 116, 119, 122, 125 and 167 more\)'):
        acd = load_acd(path)
    assert acd.barrier_force_N is None and 'barrier_force_cfc' not in acd.metadata
    assert not [c for c in acd.channels if c.kind == 'barrier_force']
    other = tmp_path / 'unit'
    other.mkdir()
    fx = [ch.curve for ch in read_ev5(BUNDLED).channels if ch.description.endswith('Fx')]
    path = _copy_test(other, [93, 94] + fx)
    text = path.read_text(encoding='latin-1').replace('|NWT|2800|MFG: FTSS MODEL: IF-988 SN: '
                                                      'DH2882Fx', '|KN|2800|MFG: FTSS MODEL: '
                                                      'IF-988 SN: DH2882Fx')
    path.write_text(text, encoding='latin-1')
    with pytest.warns(DataWarning, match=r"1 barrier Fx channels are not in newtons \(curves "
                                         r"110: unit 'KN'\): no barrier force used"):
        assert load_acd(path).barrier_force_N is None


# --- ACD CSV -------------------------------------------------------------------------------

def good_rows(n_pre=20, n=200, dt=1.0e-3):
    """Rows (t, accel_g, deformation_m) of a synthetic half-sine crash pulse."""
    t = np.arange(-n_pre, n) * dt
    on = (t >= 0) & (t <= 0.1)
    accel_g = np.where(on, -20.0 * np.sin(np.pi * t / 0.1), 0.0)
    deformation = np.where(t >= 0, 0.6 * np.sin(np.pi * np.clip(t, 0, 0.1) / 0.2), 0.0)
    return np.column_stack([t, accel_g, deformation])


def csv_text(rows, header='time_s,accel_g,deformation_m',
             meta='# impact_speed_mps: 15.0\n# test_mass_kg: 1500\n'):
    body = '\n'.join(','.join(f'{v:.6g}' for v in row) for row in rows)
    return f'# synthetic pulse\n{meta}{header}\n{body}\n'


def write(tmp_path, text, name='pulse.csv'):
    path = tmp_path / name
    path.write_text(text)
    return path


def test_csv_accel_g_is_converted_and_metadata_read(tmp_path):
    path = write(tmp_path, csv_text(good_rows()))
    acd = read_acd_csv(path)
    assert acd.source == str(path)
    assert acd.impact_speed_mps == 15.0 and acd.test_mass_kg == 1500.0
    assert acd.accel_mps2.min() == pytest.approx(-20.0 * G0, rel=1e-4)
    assert acd.metadata['impact_speed_mps'] == '15.0'
    assert acd.t_s.size == 220 and acd.contact().t_s.size == 200
    assert load_acd(path).t_s.size == 220  # dispatch on .csv


def test_csv_round_trip_is_exact(tmp_path, bundled_acd):
    path = tmp_path / 'out' / 'test.csv'
    path.parent.mkdir()
    write_acd_csv(path, bundled_acd)
    back = read_acd_csv(path)
    assert np.array_equal(back.t_s, bundled_acd.t_s)
    assert np.array_equal(back.accel_mps2, bundled_acd.accel_mps2)
    assert np.array_equal(back.deformation_m, bundled_acd.deformation_m)
    assert back.impact_speed_mps == bundled_acd.impact_speed_mps
    assert back.test_mass_kg == bundled_acd.test_mass_kg
    assert back.metadata['channels'] == '093,094'
    # the barrier force and the engine acceleration with its invalid tail (NaN) come back too
    assert np.array_equal(back.barrier_force_N, bundled_acd.barrier_force_N)
    assert np.array_equal(back.engine_accel_mps2, bundled_acd.engine_accel_mps2, equal_nan=True)
    assert np.isnan(back.engine_accel_mps2[-1]) and back.metadata['barrier_force_cfc'] == '60'
    assert [p.name for p in path.parent.iterdir()] == ['test.csv']  # temp file renamed away
    no_crush = AcdData(back.t_s, back.accel_mps2, None, 10.0, None, {'note': 'a\nb'}, 'mem')
    write_acd_csv(path, no_crush)  # overwrite in place
    again = read_acd_csv(path)
    assert again.deformation_m is None and again.test_mass_kg is None
    assert again.metadata['note'] == 'a b'
    with pytest.raises(InputError, match=r'missing[/\\]x\.csv: cannot write'):
        write_acd_csv(tmp_path / 'missing' / 'x.csv', no_crush)


def test_csv_force_and_engine_columns(tmp_path):
    rows = good_rows()
    force = np.where(rows[:, 1] < 0, 1500.0 * rows[:, 1] * G0, 0.0)  # pushes back: negative
    engine = np.where(rows[:, 0] < 0.15, 1.3 * rows[:, 1], np.nan)  # stops at 150 ms
    table = np.column_stack([rows, force, engine])
    path = write(tmp_path, csv_text(table, 'time_s,accel_g,deformation_m,barrier_force_N,'
                                           'engine_accel_mps2'))
    acd = read_acd_csv(path)
    assert np.allclose(acd.barrier_force_N, force, rtol=1e-5)
    assert np.isnan(acd.engine_accel_mps2[rows[:, 0] >= 0.15]).all()
    flipped = write(tmp_path, csv_text(np.column_stack([rows, -force]),
                                       'time_s,accel_g,deformation_m,barrier_force_N'), 'f.csv')
    with pytest.raises(InputError, match=r"f\.csv: barrier_force_N peaks at \+2\.942e\+05 N: "
                                         r'the barrier pushes the car rearwards'):
        read_acd_csv(flipped)
    inf = write(tmp_path, csv_text(np.column_stack([rows, np.where(rows[:, 0] > 0.05, np.inf,
                                                                   force)]),
                                   'time_s,accel_g,deformation_m,barrier_force_N'), 'i.csv')
    with pytest.raises(InputError, match="column 'barrier_force_N': inf is not a finite"):
        read_acd_csv(inf)


def replace_cell(text, line, column, value):
    """text with the cell at (1-based file line, 0-based column) replaced by value."""
    lines = text.splitlines()
    cells = lines[line - 1].split(',')
    cells[column] = value
    lines[line - 1] = ','.join(cells)
    return '\n'.join(lines) + '\n'


def broken_cases():
    """(file text, expected message fragment) for each user mistake the reader must name."""
    rows = good_rows()
    nonmono = rows.copy()
    nonmono[50, 0] = nonmono[49, 0]
    few = good_rows(n_pre=5, n=30)
    flipped = rows.copy()
    flipped[:, 1] *= -1
    negative = rows.copy()
    negative[:, 2] *= -1
    text = csv_text(rows)
    non_numeric = replace_cell(text, 11, 1, 'abc')
    lines = text.splitlines()
    lines[12] += ',7'  # line 13 of the file
    extra_field = '\n'.join(lines)
    with_nan = replace_cell(text, 21, 1, 'nan')
    with_inf = replace_cell(text, 21, 1, '-inf')
    return {
        'empty': ('', 'file is empty'),
        'comments only': ('# impact_speed_mps: 3\n# nothing else\n', 'file is empty'),
        'header only': ('time_s,accel_g\n', 'no data rows after the header on line 1'),
        'no header': (csv_text(rows, header='0,0,0'), 'line 4: expected a header row'),
        'no time column': (csv_text(rows, 'tim_s,accel_g,deformation_m'),
                           "unknown column 'tim_s'"),
        'time missing': (csv_text(rows[:, 1:], 'accel_g,deformation_m'),
                         "missing column 'time_s'"),
        'no accel column': (csv_text(rows[:, [0, 2]], 'time_s,deformation_m'),
                            "needs exactly one of the columns 'accel_mps2' or 'accel_g'"),
        'both accel columns': (csv_text(rows, 'time_s,accel_g,accel_mps2'),
                               "needs exactly one of the columns"),
        'non-numeric': (non_numeric, "line 11, column 'accel_g': 'abc' is not a number"),
        'extra field': (extra_field, 'line 13 has 4 fields, the header has 3'),
        'nan': (with_nan, "line 21, column 'accel_g': nan is not a finite number"),
        'inf': (with_inf, "line 21, column 'accel_g': -inf is not a finite number"),
        'time not increasing': (csv_text(nonmono),
                                "column 'time_s' is not strictly increasing at line 55"),
        'too few samples': (csv_text(few), 'only 30 samples at t >= 0 (need at least 50)'),
        'wrong sign': (csv_text(flipped),
                       'accel looks like the wrong sign (SAE: negative while decelerating)'),
        'speed missing': (csv_text(rows, meta='# test_mass_kg: 1500\n'),
                          'impact speed is missing'),
        'speed zero': (csv_text(rows, meta='# impact_speed_mps: 0\n'),
                       'impact_speed_mps must be a positive number, got 0.0'),
        'speed negative': (csv_text(rows, meta='# impact_speed_mps: -15\n'),
                           'impact_speed_mps must be a positive number'),
        'speed text': (csv_text(rows, meta='# impact_speed_mps: fast\n'),
                       "metadata impact_speed_mps 'fast' is not a number"),
        'mass zero': (csv_text(rows, meta='# impact_speed_mps: 15\n# test_mass_kg: 0\n'),
                      'test_mass_kg must be a positive number, got 0.0'),
        'deformation negative': (csv_text(negative), 'deformation_m is mostly negative'),
        'speed twice': (csv_text(rows, meta='# impact_speed_mps: 15\n# impact_speed_mps: 99\n'),
                        'line 3: metadata impact_speed_mps given again (first on line 2)'),
        'mass twice': (csv_text(rows, meta='# impact_speed_mps: 15\n# test_mass_kg: 1500\n'
                                           '# note: a\n# test_mass_kg: 1.5\n'),
                       'line 5: metadata test_mass_kg given again (first on line 3)'),
        **{f'cfc {bad}': (csv_text(rows, meta=f'# impact_speed_mps: 15\n# accel_cfc: {bad}\n'),
                          f"metadata accel_cfc '{bad}' is not a CFC class of SAE J211")
           for bad in ('inf', 'banana', '-60', '0', 'nan', '59.5', '1e300')},
        'force cfc': (csv_text(rows, meta='# impact_speed_mps: 15\n# barrier_force_cfc: 100\n'),
                      "metadata barrier_force_cfc '100' is not a CFC class"),
    }


def test_metadata_the_reader_does_not_use_may_repeat(tmp_path):
    rows = good_rows()
    meta = '# impact_speed_mps: 15\n# note: first\n# note: second\n# accel_cfc: 60\n'
    acd = read_acd_csv(write(tmp_path, csv_text(rows, meta=meta)))
    assert acd.impact_speed_mps == 15.0 and acd.metadata['note'] == 'second'


@pytest.mark.parametrize('case', list(broken_cases()))
def test_each_broken_csv_gets_one_clear_line(tmp_path, case):
    text, fragment = broken_cases()[case]
    path = write(tmp_path, text, name='bad.csv')
    with pytest.raises(InputError) as err:
        read_acd_csv(path)
    message = str(err.value)
    assert message.startswith(f'{path}: ') and '\n' not in message
    assert fragment in message


def test_missing_file_and_unknown_format(tmp_path):
    with pytest.raises(InputError, match=r'nope\.csv: file not found'):
        read_acd_csv(tmp_path / 'nope.csv')
    with pytest.raises(InputError, match=r'nope\.csv: file not found'):
        load_acd(tmp_path / 'nope.csv')
    with pytest.raises(InputError, match=r'nope\.mat: file not found'):
        load_acd(tmp_path / 'nope.mat')
    other = write(tmp_path, 'x', name='pulse.mat')
    with pytest.raises(InputError, match=r'pulse\.mat: unknown crash-data format'):
        load_acd(other)


# --- broken EV5 ----------------------------------------------------------------------------

def copy_bundled(tmp_path, curves=('093', '094')):
    for suffix in ('EV5',) + curves:
        shutil.copy(BUNDLED.with_suffix('.' + suffix), tmp_path)
    return tmp_path / BUNDLED.name


def test_ev5_folder_problems(tmp_path):
    with pytest.raises(InputError, match='expected exactly one .EV5 file in the folder, found 0'):
        load_acd(tmp_path)
    with pytest.raises(InputError, match=r'v1\.EV5: file not found'):
        read_ev5(tmp_path / 'v1.EV5')


def test_ev5_missing_section_and_bad_number(tmp_path):
    path = copy_bundled(tmp_path)
    text = path.read_text(encoding='latin-1')
    path.write_text(text.split('----- INSTRUMENTATION -----')[0], encoding='latin-1')
    with pytest.raises(InputError, match=f'^{path}: no INSTRUMENTATION section'):
        read_ev5(path)
    path.write_text(text.replace('|1719|1514|', '|heavy|1514|'), encoding='latin-1')
    with pytest.raises(InputError, match=r"VEHICLE field 10 \(test weight, kg\) 'heavy'"):
        read_ev5(path)


def test_ev5_missing_or_broken_channel_file(tmp_path):
    path = copy_bundled(tmp_path, curves=('093',))
    test = read_ev5(path)
    assert [c.curve for c in body_channels(test)] == [93]  # only files that exist
    assert ev5_to_acd(test).metadata['channels'] == '093'
    with pytest.raises(InputError, match=r'v10146\.094: channel file of curve 94 not found'):
        test.load(94)
    (tmp_path / 'v10146.094').write_text('0.0\t1.0\n0.1\tbad\n')
    with pytest.raises(InputError, match=r'v10146\.094: not a two-column numeric table'):
        read_ev5(path).load(94)
    (tmp_path / 'v10146.093').unlink()
    (tmp_path / 'v10146.094').unlink()
    with pytest.raises(InputError, match='no rear-seat-crossmember X accelerometer'):
        load_acd(path)


# --- hardening (issue 8): special files, limits, physical ranges, truncation ------------------

def _pulse_csv(path, speed='15.0', mass='1500', end=0.2, scale=1.0, prefix=b'', nl='\n'):
    t = np.arange(-0.01, end, 1e-3)
    a = np.where((t >= 0) & (t < 0.1), -150.0 * np.sin(np.pi * np.clip(t, 0, 0.1) / 0.1), 0.0)
    lines = [f'# impact_speed_mps: {speed}', f'# test_mass_kg: {mass}', 'time_s,accel_mps2']
    lines += [f'{ti:.4f},{ai * scale:.6g}' for ti, ai in zip(t, a)]
    path.write_bytes(prefix + (nl.join(lines) + nl).encode())
    return path


def test_special_and_oversized_files_are_refused_before_reading(tmp_path):
    fifo = tmp_path / 'fifo.csv'
    os.mkfifo(fifo)  # reading it would block until a writer comes
    zero = tmp_path / 'zero.csv'
    zero.symlink_to('/dev/zero')  # reading it would never end
    folder = tmp_path / 'folder.csv'
    folder.mkdir()
    big = tmp_path / 'big.csv'
    with open(big, 'wb') as fh:
        fh.truncate(65 << 20)  # sparse: 65 MiB without writing them
    for path, words in ((fifo, 'pipe (FIFO), not a regular file'),
                        (zero, 'character device, not a regular file'),
                        (folder, 'a folder, not a regular file'),
                        (big, 'larger than the limit of 64 MiB')):
        with pytest.raises(InputError, match=re.escape(words)):
            load_acd(path)
    ev5 = tmp_path / 'ev5'
    shutil.copytree(BUNDLED.parent, ev5)
    (ev5 / 'v10146.093').unlink()
    os.mkfifo(ev5 / 'v10146.093')
    with pytest.raises(InputError, match='093: channel file of curve 93 is a pipe'):
        load_acd(ev5)


def test_bom_and_crlf_are_accepted(tmp_path):
    plain = read_acd_csv(_pulse_csv(tmp_path / 'a.csv'))
    bom = read_acd_csv(_pulse_csv(tmp_path / 'b.csv', prefix=b'\xef\xbb\xbf', nl='\r\n'))
    np.testing.assert_array_equal(bom.accel_mps2, plain.accel_mps2)
    assert bom.impact_speed_mps == 15.0


@pytest.mark.parametrize('kwargs, words', [
    ({'speed': '150'}, 'above the 100 m/s of a vehicle crash test (km/h given as m/s? 150 km/h'),
    ({'speed': '1e308'}, 'above the 100 m/s'),
    ({'speed': '1e-300'}, 'below the 0.1 m/s'),
    ({'mass': '1e-300'}, 'outside 10 kg to 100 t'),
    ({'mass': '2e5'}, 'outside 10 kg to 100 t'),
    ({'scale': 1e306}, 'beyond the 1000 g of any vehicle crash'),
    ({'scale': 70.0}, 'beyond the 1000 g'),
])
def test_physical_ranges_are_checked_at_the_edge(tmp_path, kwargs, words):
    with pytest.raises(InputError, match=re.escape(words)):
        read_acd_csv(_pulse_csv(tmp_path / 'a.csv', **kwargs))


def test_a_record_cut_mid_pulse_is_warned_about(tmp_path, recwarn):
    read_acd_csv(_pulse_csv(tmp_path / 'full.csv'))
    load_acd()
    assert not [w for w in recwarn if issubclass(w.category, TruncatedRecordWarning)]
    with pytest.warns(TruncatedRecordWarning, match=r'ends at 69 ms .* cut mid-pulse'):
        read_acd_csv(_pulse_csv(tmp_path / 'cut.csv', end=0.07))


@pytest.mark.parametrize('curve', ['1e300', 'nan', '0', '1000', '93.5', 'abc'])
def test_ev5_curve_numbers_must_be_whole_numbers_naming_a_file(tmp_path, curve):
    ev5 = tmp_path / 'ev5'
    shutil.copytree(BUNDLED.parent, ev5)
    head = ev5 / 'v10146.EV5'
    text = head.read_text(encoding='latin-1').replace('\n1|93|', f'\n1|{curve}|')
    head.write_text(text, encoding='latin-1')
    with pytest.raises(InputError, match='curve number'):
        load_acd(ev5)
