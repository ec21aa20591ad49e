"""Fuzz the offline command line (issue 8): a fixed seed, a few hundred generated inputs (ACD CSV,
NHTSA EV5, parameter YAML, MCAP, command-line arguments), each one either accepted with a valid
result or refused with one `mkm: error:` line and exit 2. Never a traceback, never a hang over
60 s, never a file touched but the named outputs (checksums of every file before and after).

Most cases run in-process through mkm_ros.cli.main.main (fast); a sample also runs as real
subprocesses. The generators share nothing with the readers they test.
"""
import contextlib
import fnmatch
import hashlib
import io
import json
import math
import os
import signal
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest

from mkm_ros.cli.main import main

ROOT = Path(__file__).resolve().parent.parent
BUNDLED = ROOT / 'mkm_ros' / 'data' / 'nhtsa_v10146'
CONFIG = ROOT / 'config' / 'barrier_nhtsa.yaml'
SEED = 20261215
HANG_S = 60
TINY = ['--particles', '3', '--iterations', '2', '--polish', 'none', '--quiet']
POLISHED = ['--particles', '3', '--iterations', '2', '--quiet']  # the default path, slower
OUTPUTS = ('out.json', 'out.csv', 'out_*.png')  # names or fnmatch patterns
TOKENS = ['nan', 'inf', '-inf', '1e308', '-1e308', '1e-320', '', 'abc', '0x10', '1,2', ' ',
          '\u0661\u0662', '1e5', '-0', '1' * 400, '1e', '--1', '\x00']


@dataclass
class Case:
    """Files to create in a fresh folder ({d} in argv is that folder), and the argv."""

    name: str
    argv: list
    files: dict = field(default_factory=dict)  # name -> bytes | ('fifo',) | ('link', target)
    outputs: tuple = ()  # names of the files the command may write


# -- generators (independent of the package) --------------------------------------------------
def _pulse(rng, dt=None, end=None):
    dt = dt or float(rng.choice([1e-4, 5e-4, 1e-3, 2e-3]))
    end = end or float(rng.uniform(0.15, 0.3))
    t = np.arange(-0.01, end, dt)
    width, peak = rng.uniform(0.07, 0.12), rng.uniform(150.0, 450.0)
    a = np.where((t >= 0) & (t < width), -peak * np.sin(np.pi * np.clip(t, 0, width) / width), 0.0)
    return t, a + rng.normal(0.0, 2.0, t.size)


def _csv(t, a, speed='15.0', mass='1500', header='time_s,accel_mps2', sep=',', nl='\n'):
    lines = [f'# impact_speed_mps: {speed}'] if speed is not None else []
    lines += [f'# test_mass_kg: {mass}'] if mass is not None else []
    lines.append(header.replace(',', sep))
    lines += [f'{ti:.6g}{sep}{ai:.6g}' for ti, ai in zip(t, a)]
    return (nl.join(lines) + nl).encode()


def _csv_variant(rng, i):
    t, a = _pulse(rng)
    kind = i % 17
    if kind == 0:
        return 'valid', _csv(t, a)
    if kind == 1:
        return 'bom+crlf', b'\xef\xbb\xbf' + _csv(t, a, nl='\r\n')
    if kind == 2:
        return 'accel_g', _csv(t, a / 9.80665, header='time_s,accel_g')
    if kind == 3:
        lines = _csv(t, a).decode().splitlines()
        k = int(rng.integers(3, len(lines)))
        cells = lines[k].split(',')
        cells[int(rng.integers(0, 2))] = str(rng.choice(TOKENS))
        lines[k] = ','.join(cells)
        return 'bad cell', '\n'.join(lines).encode()
    if kind == 4:
        head = str(rng.choice(['time_s', 'accel_mps2', 'time_s,accel_mps2,accel_g', 't,accel_mps2',
                               'TIME_S,ACCEL_MPS2', 'time_s,time_s', 'time_s,accel_mps2,x']))
        return 'bad header', _csv(t, a, header=head)
    if kind == 5:
        return 'speed', _csv(t, a, speed=str(rng.choice(TOKENS + ['0', '-1', '150', '1e-300',
                                                                  '57.09', '99.9'])))
    if kind == 6:
        return 'mass', _csv(t, a, mass=str(rng.choice(TOKENS + ['0', '5', '1e5', '2e5',
                                                                '1.719', '1719000'])))
    if kind == 7:
        return 'time scale', _csv(t * float(rng.choice([1e3, 1e5, 1e-3, -1.0])), a)
    if kind == 8:
        order = rng.permutation(t.size) if rng.random() < 0.5 else np.r_[0:t.size, t.size - 1]
        return 'time order', _csv(t[order], a[order])
    if kind == 9:
        cut = float(rng.uniform(0.02, 0.08))
        return 'truncated', _csv(t[t < cut], a[t < cut])
    if kind == 10:
        n = int(rng.integers(0, 60))
        return 'few rows', _csv(t[:n], a[:n])
    if kind == 11:
        return 'garbage', bytes(rng.integers(0, 256, int(rng.integers(0, 4000)), dtype=np.uint8))
    if kind == 12:
        return 'scale', _csv(t, a * float(rng.choice([1e6, -1.0, 1e-300, 1e300, 0.0])))
    if kind == 13:
        return 'separator', _csv(t, a, sep=str(rng.choice([';', '\t', ' ', ',,'])))
    if kind == 14:
        return 'comments only', b'# impact_speed_mps: 15\n# nothing else\n'
    if kind == 15:
        return 'long line', _csv(t, a) + b'1' * 200_000 + b',2\n'
    return 'nul bytes', _csv(t, a).replace(b'\n', b'\x00\n', 5)


def csv_cases(rng, n):
    cases = []
    for i in range(n):
        name, data = _csv_variant(rng, i)
        verb = ['fit', '--acd', '{d}/a.csv'] + (POLISHED if i % 22 == 3 else TINY)
        if i % 5 == 0:
            verb = ['simulate', '--acd', '{d}/a.csv', '--csv', '{d}/out.csv']
        elif i % 7 == 1:  # with its JSON and plots (slower: matplotlib)
            verb += ['--json', '{d}/out.json']
        cases.append(Case(f'csv {i} {name}', verb, {'a.csv': data}, OUTPUTS))
    specials = {'fifo': ('fifo',), 'dev zero': ('link', '/dev/zero'), 'folder': ('dir',),
                'missing': None}
    for name, spec in specials.items():
        files = {'a.csv': spec} if spec else {}
        cases.append(Case(f'csv special {name}', ['fit', '--acd', '{d}/a.csv'] + TINY, files))
    return cases


def _ev5_files(barrier: bool):
    """The bundled test's header and its body channels (and the 174 barrier load cells)."""
    return {p.name: p.read_bytes() for p in BUNDLED.iterdir() if p.name != 'SOURCE.md'
            and (barrier or p.suffix in ('.EV5', '.093', '.094', '.095', '.096', '.097', '.098',
                                         '.099', '.100'))}


def _set_field(text, section, row_filter, index, value):
    lines, current = text.split('\n'), None
    for k, line in enumerate(lines):
        if line.startswith('-----'):
            current = line.strip('- \r')
        elif current == section and row_filter(line):
            cells = line.split('|')
            if index < len(cells):
                cells[index] = value
                lines[k] = '|'.join(cells)
    return '\n'.join(lines)


def ev5_cases(rng, n):
    cases = []
    body = ('93', '94', '95', '96', '97', '98', '99', '100')
    for i in range(n):
        files = _ev5_files(barrier=i % 12 == 5)
        head = files['v10146.EV5'].decode('latin-1')
        kind, tok = i % 8, str(rng.choice(TOKENS + ['1e300', '0', '1000', '93.5', '-5']))
        if kind == 0:
            curve = str(rng.choice(body))
            head = _set_field(head, 'INSTRUMENTATION', lambda ln: ln.split('|')[1:2] == [curve],
                              1, tok)
        elif kind == 1:
            head = _set_field(head, 'VEHICLE', lambda ln: ln.startswith('1|'), 10, tok)
        elif kind == 2:
            head = _set_field(head, 'VEHICLE', lambda ln: ln.startswith('1|'), 41, tok)
        elif kind == 3:
            section = rng.choice(['TEST', 'VEHICLE', 'INSTRUMENTATION'])
            head = head.replace(f'----- {section} -----', '')
        elif kind == 4:
            head = head[:int(rng.integers(0, len(head)))]
        elif kind == 5:
            ch = f'v10146.{int(rng.choice(body)):03d}'
            rows = files[ch].decode().split('\n')
            rows[int(rng.integers(0, len(rows) - 1))] = f'{tok}\t{tok}'
            files[ch] = '\n'.join(rows).encode()
        elif kind == 6:
            ch = f'v10146.{int(rng.choice(body)):03d}'
            files[ch] = (b'' if rng.random() < 0.3 else ('fifo',) if rng.random() < 0.5
                         else bytes(rng.integers(0, 256, 500, dtype=np.uint8)))
        files['v10146.EV5'] = head.encode('latin-1')
        out = ['--json', '{d}/out.json'] if i % 8 == 7 else []
        cases.append(Case(f'ev5 {i} kind {kind} {tok!r}', ['fit', '--acd', '{d}'] + out + TINY,
                          files, OUTPUTS))
    return cases


def yaml_cases(rng, n):
    base = ("/**:\n  ros__parameters:\n    acd: '{d}/a.csv'\n    polish:\n      method: none\n"
            "    pso:\n      particles: 3\n      iterations: 2\n")
    t, a = _pulse(rng)
    pulse = _csv(t, a)
    keys = ['pso.seed', 'scenario.dt_s', 'scenario.v0_mps', 'k1', 'c3', 'bounds.k_min',
            'scenario.kind', 'model.masses_kg', 'objective.window_end_s', 'bogus.key',
            'scenario.max_duration_s', 'model.scale_to_test_mass']
    values = ['1e5', '1.0e5', 'nan', '.inf', '-1', 'abc', '[1, 2]', '{a: 1}', 'true', '~', '1e400',
              '0x10', "'1e5'", '[1e4]', '[]', '0.0005', '3', '[900, 0, 50, 180, 40, 45, 5]']
    bomb = 'a: &a [1,1,1,1,1,1,1,1,1]\n' + ''.join(
        f'{c}: &{c} [{",".join([f"*{p}"] * 9)}]\n' for p, c in zip('abcdefgh', 'bcdefghi'))
    whole = {'alias bomb': bomb, 'deep': '[' * 5000 + ']' * 5000, 'list': '[1, 2]\n',
             'params list': '/**:\n  ros__parameters: [1, 2]\n', 'no params': '/**:\n  x: 1\n',
             'empty': '', 'tabs': '/**:\n\tros__parameters: {}\n', 'bom': '\ufeff' + base,
             'huge': base + '#' * (2 << 20), 'duplicate': base + base,
             'packaged': CONFIG.read_text()}
    quiet = ['--quiet']
    cases = [Case(f'yaml {name}', ['fit', '--config', '{d}/c.yaml'] + quiet,
                  {'c.yaml': text.encode(), 'a.csv': pulse}) for name, text in whole.items()]
    cases[-1].argv += ['--acd', '{d}/a.csv'] + TINY  # the packaged config's own PSO is large
    cases.append(Case('yaml garbage', ['fit', '--config', '{d}/c.yaml'] + quiet,
                      {'c.yaml': bytes(rng.integers(0, 256, 3000, dtype=np.uint8))}))
    cases.append(Case('yaml fifo', ['fit', '--config', '{d}/c.yaml'] + quiet,
                      {'c.yaml': ('fifo',)}))
    for i in range(n - len(cases)):
        key, value = str(rng.choice(keys)), str(rng.choice(values))
        section, _, leaf = key.rpartition('.')
        extra = (f'    {leaf}: {value}\n' if not section
                 else f'    {section}:\n      {leaf}: {value}\n')
        verb = (['simulate', '--config', '{d}/c.yaml', '--csv', '{d}/out.csv'] if i % 3 == 0
                else ['fit', '--config', '{d}/c.yaml'] + quiet)
        cases.append(Case(f'yaml {i} {key}={value}', verb,
                          {'c.yaml': (base + extra).encode(), 'a.csv': pulse}, OUTPUTS))
    return cases


def cli_cases(rng, n):
    sets = ['k1=1e5', 'k1=-1', 'c3=0', 'k9=1', 'pso.seed=-1', 'scenario.kind=bogus', '=5', 'k1',
            'k1==5', 'model.masses_kg=[900, 0, 50, 180, 40, 45, 5]', 'scenario.v0_mps=1e308',
            'bounds.k_min=[2e6]', 'scenario.max_duration_s=0.01', 'objective.window_end_s=0.05',
            'scenario.dt_s=0.02', 'acd=/dev/zero', 'acd={d}', 'scenario.duration_s=5',
            'model.masses_kg=[1e-300, 1, 1, 1, 1, 1, 1]', 'k1=1e5', 'c1=2.5e4', 'pso.c1=1e1']
    ints = ['ten', '-1', '0', '1e3', '2.5', '', '99999999999999999999', '2', '3']
    outs = ['{d}/o.json', '{d}', '/dev/null', '{d}/no/such/o.json', '{d}/p.json', '{d}/o.json']
    cases = []
    for i in range(n):
        verb = str(rng.choice(['fit'] * 5 + ['simulate'] * 5 + ['diagnose', 'fitt', '']))
        argv = [verb] if verb else []
        if verb == 'simulate':
            argv += ['--csv', str(rng.choice(outs[:4] + ['{d}/o.csv']))]
            if rng.random() < 0.5:
                argv += ['--parameters', str(rng.choice(['table1', 'table2', 'table3',
                                                         '{d}/p.json', '{d}/missing.json']))]
        else:
            argv += ['--particles', str(rng.choice(ints)), '--iterations',
                     str(rng.choice(ints[-3:])), '--quiet']
            argv += ['--polish', 'none'] if verb == 'fit' and rng.random() < 0.9 else []
        if verb and rng.random() < 0.8:
            argv += ['--acd', '{d}/a.csv']  # else the bundled NHTSA test
        for _ in range(int(rng.integers(0, 3))):
            argv += ['--set', str(rng.choice(sets))]
        if rng.random() < (0.5 if verb == 'simulate' else 0.15):
            argv += ['--json', str(rng.choice(outs))]
        if rng.random() < 0.15:
            argv += [str(rng.choice(['--bogus', '--scenario', '--scenario=force', '-x']))]
        params = {'parameters': {f'{k}{j}': float(rng.choice([1e5, 1e-300, 1e300, -1.0]))
                                 for k in 'kc' for j in range(1, 7)}}
        p_json = (json.dumps(params) if rng.random() < 0.6 else
                  str(rng.choice(['[1, 2]', '{"parameters": NaN}', '{', ''])))
        t, a = _pulse(rng)
        cases.append(Case(f'cli {i}', argv, {'p.json': p_json.encode(), 'a.csv': _csv(t, a)},
                          ('o.json', 'o.csv', 'p.json', 'o_*.png', 'p_*.png')))
    return cases


def mcap_cases(rng, n):
    """Random bytes and MCAP-looking files with damaged chunks, for `mkm compare`."""
    from mcap.writer import CompressionType, Writer
    buf = io.BytesIO()
    w = Writer(buf, compression=CompressionType.ZSTD, chunk_size=512)
    w.start()
    sid = w.register_schema(name='std_msgs/msg/String', encoding='ros2msg', data=b'string data')
    cid = w.register_channel(topic='/simulator/run_event', message_encoding='cdr', schema_id=sid)
    for i in range(100):
        w.add_message(channel_id=cid, log_time=i, publish_time=i, data=bytes(rng.integers(
            0, 256, 60, dtype=np.uint8)))
    w.finish()
    good = buf.getvalue()
    cases = []
    for i in range(n):
        data = bytearray(good)
        if i % 3 == 0:
            data = bytearray(rng.integers(0, 256, int(rng.integers(0, 3000)), dtype=np.uint8))
        elif i % 3 == 1:
            data = data[:int(rng.integers(8, len(data)))]
        else:
            for k in rng.integers(8, len(data) - 8, 10):
                data[k] ^= 0xA5
        cases.append(Case(f'mcap {i}', ['compare', '{d}/r.mcap', '--json', '{d}/c.json'],
                          {'r.mcap': bytes(data)}, ('c.json',)))
    return cases


def all_cases():
    rng = np.random.default_rng(SEED)
    return (csv_cases(rng, 110) + ev5_cases(rng, 48) + yaml_cases(rng, 56) + cli_cases(rng, 80)
            + mcap_cases(rng, 12))


CASES = all_cases()


# -- running and judging ---------------------------------------------------------------------
def materialise(case, folder: Path) -> None:
    for name, spec in case.files.items():
        path = folder / name
        if isinstance(spec, bytes):
            path.write_bytes(spec.replace(b'{d}', str(folder).encode()))
        elif spec == ('fifo',):
            os.mkfifo(path)
        elif spec == ('dir',):
            path.mkdir()
        else:
            path.symlink_to(spec[1])


def argv_of(case, folder: Path) -> list:
    return [a.replace('{d}', str(folder)) for a in case.argv]


def snapshot(folders) -> dict:
    """sha256 of every regular file under folders (not following links), kind of the others."""
    out = {}
    for top in folders:
        for dirpath, dirnames, filenames in os.walk(top):
            for name in filenames + dirnames:
                p = Path(dirpath) / name
                if p.is_symlink() or not p.is_file():
                    out[p] = 'link' if p.is_symlink() else 'dir' if p.is_dir() else 'special'
                else:
                    out[p] = hashlib.sha256(p.read_bytes()).hexdigest()
    return out


class Hang(Exception):
    pass


@contextlib.contextmanager
def deadline(seconds):
    def fire(signum, frame):
        raise Hang(f'no answer after {seconds} s')
    old = signal.signal(signal.SIGALRM, fire)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)


def run_in_process(argv):
    err, out = io.StringIO(), io.StringIO()
    with deadline(HANG_S), contextlib.redirect_stderr(err), contextlib.redirect_stdout(out):
        try:
            code = main(argv)
        except SystemExit as exc:  # --help, --version
            code = exc.code if isinstance(exc.code, int) else 0
    return code, err.getvalue()


def check_output_file(path: Path) -> None:
    """A named output of an accepted command holds a valid result."""
    data = path.read_bytes()
    assert data, f'{path.name}: empty output'
    if data.startswith(b'{'):
        doc = json.loads(data, parse_constant=lambda c: pytest.fail(f'{path.name}: {c} in JSON'))
        if 'error' in doc:
            assert isinstance(doc['error'], float) and math.isfinite(doc['error'])
    elif not data.startswith(b'\x89PNG'):  # the CSV of simulate
        rows = [ln for ln in data.decode().splitlines() if ln and not ln.startswith('#')]
        values = np.array([[float(v) for v in ln.split(',')] for ln in rows[1:]])
        assert values.size and np.all(np.isfinite(values)), f'{path.name}: non-finite values'
    else:
        assert data.startswith(b'\x89PNG') and data.rstrip().endswith(b'IEND\xaeB`\x82')


def judge(case, folder: Path, code, stderr: str, before: dict, after: dict) -> str:
    """'accepted' or 'refused'; fails the test on anything else."""
    assert 'Traceback' not in stderr, f'{case.name}: traceback\n{stderr}'
    lines = [ln for ln in stderr.splitlines() if ln.strip() and not ln.startswith('\r')]
    errors = [ln for ln in lines if ln.startswith('mkm: error: ')]
    assert all(ln.startswith('mkm: ') for ln in lines), f'{case.name}: stray stderr\n{stderr}'
    changed = {p for p in set(before) | set(after) if before.get(p) != after.get(p)}
    argv = argv_of(case, folder)
    inputs = {Path(v) for k, v in zip(argv, argv[1:])
              if k in ('--acd', '--config', '--parameters')}
    inputs |= {Path(a) for a in argv if a.endswith('.mcap')}
    allowed = {p for p in changed if p.parent == folder and p not in inputs
               and any(fnmatch.fnmatch(p.name, pat) for pat in case.outputs)}
    allowed = allowed if code == 0 else set()
    assert changed <= allowed, f'{case.name}: touched {sorted(map(str, changed - allowed))}'
    assert not [p for p in after if p.name.endswith('.tmp')], f'{case.name}: temporary left'
    if code == 0:
        assert not errors, f'{case.name}: exit 0 with an error line\n{stderr}'
        for p in changed:
            check_output_file(p)
        return 'accepted'
    assert code == 2 and len(errors) == 1 and len(errors[0]) < 1000, \
        f'{case.name}: exit {code}, expected one error line and exit 2\n{stderr}'
    return 'refused'


def _watched(folder: Path):
    return [folder, ROOT / 'config', BUNDLED]


@pytest.fixture(scope='module')
def outcomes():
    return {}


@pytest.mark.parametrize('case', CASES, ids=[c.name for c in CASES])
def test_fuzz_case(case, tmp_path, outcomes):
    materialise(case, tmp_path)
    before = snapshot(_watched(tmp_path))
    code, stderr = run_in_process(argv_of(case, tmp_path))
    outcomes[case.name] = judge(case, tmp_path, code, stderr, before,
                                snapshot(_watched(tmp_path)))


def test_fuzz_classes_are_both_present(outcomes):
    """The generated inputs are not all refused (or all accepted): the fuzz tests both paths."""
    kinds = list(outcomes.values())
    if len(kinds) < len(CASES):
        pytest.skip('runs after the whole fuzz set')
    assert kinds.count('accepted') >= 0.15 * len(kinds)
    assert kinds.count('refused') >= 0.4 * len(kinds)


SUBPROCESS_SAMPLE = CASES[::50]


@pytest.mark.parametrize('case', SUBPROCESS_SAMPLE, ids=[c.name for c in SUBPROCESS_SAMPLE])
def test_fuzz_case_in_a_real_process(case, tmp_path):
    materialise(case, tmp_path)
    before = snapshot(_watched(tmp_path))
    env = dict(os.environ, PYTHONPATH=str(ROOT), MPLBACKEND='Agg')
    p = subprocess.run([sys.executable, '-m', 'mkm_ros', *argv_of(case, tmp_path)],
                       capture_output=True, text=True, env=env, timeout=HANG_S,
                       stdin=subprocess.DEVNULL)
    judge(case, tmp_path, p.returncode, p.stderr, before, snapshot(_watched(tmp_path)))
