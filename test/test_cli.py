"""The `mkm` command line: outputs of simulate and fit, and one clear line for every bad input."""
import json
import os
import subprocess
import sys

import numpy as np
import pytest

from mkm_ros.cli.main import main
from mkm_ros.data.load import bundled_acd_path

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _acd(path, rows=None, speed='15.0', mass='1500', header='time_s,accel_mps2,deformation_m'):
    t = np.arange(-0.01, 0.2, 1e-3)
    a = np.where((t >= 0) & (t < 0.1), -150.0 * np.sin(np.pi * np.clip(t, 0, 0.1) / 0.1), 0.0)
    lines = []
    if speed is not None:
        lines.append(f'# impact_speed_mps: {speed}')
    if mass is not None:
        lines.append(f'# test_mass_kg: {mass}')
    lines.append(header)
    if rows is None:
        rows = [f'{ti:.4f},{ai:.6f},{max(0.0, 15 * ti):.6f}' for ti, ai in zip(t, a)]
    path.write_text('\n'.join(lines + rows) + '\n')
    return str(path)


def _run(capsys, argv):
    code = main(argv)
    err = capsys.readouterr().err.strip().splitlines()
    return code, err


def test_simulate_writes_per_mass_columns(tmp_path, capsys):
    out = tmp_path / 'sim.csv'
    code, _ = _run(capsys, ['simulate', '--config', os.path.join(ROOT, 'config/paper_myvi.yaml'),
                            '--csv', str(out)])
    assert code == 0
    header = [ln for ln in out.read_text().splitlines() if not ln.startswith('#')][0].split(',')
    assert header[:4] == ['t_s', 'x1_m', 'v1_mps', 'a1_mps2'] and header[-1] == 'deformation_m'
    assert len(header) == 1 + 3 * 7 + 1


def test_set_overrides_a_parameter(tmp_path, capsys):
    out = tmp_path / 'sim.json'
    base = ['simulate', '--config', os.path.join(ROOT, 'config/paper_myvi.yaml'), '--csv',
            str(tmp_path / 's.csv'), '--json', str(out)]
    assert main(base) == 0
    peak1 = json.loads(out.read_text())['peak_body_accel_mps2']
    assert main(base + ['--set', 'k1=300000']) == 0
    peak2 = json.loads(out.read_text())['peak_body_accel_mps2']
    assert json.loads(out.read_text())['parameters']['k1'] == 300000.0 and peak2 != peak1


def test_fit_json_contract(tmp_path, capsys):
    out = tmp_path / 'fit.json'
    code, _ = _run(capsys, ['fit', '--acd', _acd(tmp_path / 'a.csv'), '--particles', '8',
                            '--iterations', '5', '--seed', '3', '--json', str(out), '--quiet'])
    assert code == 0
    res = json.loads(out.read_text())
    assert set(res) >= {'error', 'parameters', 'pso', 'history', 'metrics', 'wall_time_s'}
    assert sorted(res['parameters']) == sorted([f'{kc}{i}' for kc in 'kc' for i in range(1, 7)])
    assert len(res['history']) == 6 and res['history'][-1] == res['pso_error']
    assert res['error'] <= res['pso_error']  # the polish never loses
    assert set(res['metrics']['iso18571']) >= {'corridor', 'phase', 'magnitude', 'slope',
                                               'overall'}
    for name in ('fit_acceleration.png', 'fit_deformation.png', 'fit_convergence.png'):
        assert (tmp_path / name).stat().st_size > 1000


BAD_ACD = {
    'missing file': (lambda p: str(p / 'nope.csv'), 'not found'),
    'empty file': (lambda p: (p / 'e.csv').write_text('') or str(p / 'e.csv'), 'empty'),
    'missing column': (lambda p: _acd(p / 'a.csv', header='time_s,deformation_m'), 'accel'),
    'wrong column': (lambda p: _acd(p / 'a.csv', header='t,accel_mps2,deformation_m'), 'time_s'),
    'non-numeric': (lambda p: _acd(p / 'a.csv', rows=['0.0,abc,0.0'] * 60), 'number'),
    'nan value': (lambda p: _acd(p / 'a.csv', rows=[f'{i * 1e-3},nan,0' for i in range(60)]),
                  'nan'),
    'time not increasing': (lambda p: _acd(p / 'a.csv',
                                           rows=[f'{(i % 30) * 1e-3},-1,0' for i in range(60)]),
                            'increasing'),
    'too few samples': (lambda p: _acd(p / 'a.csv', rows=[f'{i * 1e-3},-1,0' for i in range(20)]),
                        '50'),
    'wrong sign': (lambda p: _acd(p / 'a.csv', rows=[f'{i * 1e-3},50,0' for i in range(100)]),
                   'sign'),
    'speed missing': (lambda p: _acd(p / 'a.csv', speed=None), 'impact_speed_mps'),
    'speed zero': (lambda p: _acd(p / 'a.csv', speed='0'), 'impact_speed_mps'),
}


@pytest.mark.parametrize('case', sorted(BAD_ACD))
def test_bad_crash_data_gives_one_line(tmp_path, capsys, case):
    make, words = BAD_ACD[case]
    out = tmp_path / 'out.json'
    code, err = _run(capsys, ['fit', '--acd', make(tmp_path), '--json', str(out), '--quiet'])
    assert code != 0
    assert len(err) == 1 and err[0].startswith('mkm: error: ') and words.lower() in err[0].lower()
    assert not out.exists() and not list(tmp_path.glob('*.png'))


BAD_SETTINGS = {
    'zero mass': (['--set', 'model.masses_kg=[900, 0, 50, 180, 40, 45, 5]'], 'model.masses_kg'),
    'negative mass': (['--set', 'model.masses_kg=[900, -1, 50, 180, 40, 45, 5]'],
                      'model.masses_kg'),
    'negative stiffness': (['--set', 'k3=-5'], 'k3'),
    'zero damping': (['--set', 'c2=0'], 'c2'),
    'bounds crossed': (['--set', 'bounds.k_min=[2e6]', '--set', 'bounds.k_max=[1e6]'], 'bound'),
    'no particles': (['--particles', '0'], 'pso.particles'),
    'no iterations': (['--iterations', '0'], 'pso.iterations'),
    'unknown parameter': (['--set', 'k9=1'], 'k9'),
    'bad --set': (['--set', 'k1'], '--set'),
}


@pytest.mark.parametrize('case', sorted(BAD_SETTINGS))
def test_bad_settings_give_one_line(tmp_path, capsys, case):
    extra, words = BAD_SETTINGS[case]
    out = tmp_path / 'out.json'
    code, err = _run(capsys, ['fit', '--acd', _acd(tmp_path / 'a.csv'), '--json', str(out),
                              '--quiet']
                     + extra)
    assert code != 0
    assert len(err) == 1 and err[0].startswith('mkm: error: ') and words in err[0]
    assert not out.exists()


def test_missing_config_and_unwritable_output(tmp_path, capsys):
    code, err = _run(capsys, ['fit', '--config', str(tmp_path / 'none.yaml')])
    assert code != 0 and len(err) == 1 and 'none.yaml' in err[0]
    code, err = _run(capsys, ['fit', '--json', str(tmp_path / 'no' / 'dir' / 'x.json')])
    assert code != 0 and len(err) == 1 and 'does not exist' in err[0]


def test_bad_input_in_a_real_process_has_no_traceback(tmp_path):
    env = dict(os.environ, PYTHONPATH=ROOT)
    p = subprocess.run([sys.executable, '-m', 'mkm_ros', 'fit', '--acd', str(tmp_path / 'x.csv')],
                       capture_output=True, text=True, env=env, timeout=60)
    assert p.returncode == 2
    assert p.stderr.strip().splitlines() == [f'mkm: error: {tmp_path / "x.csv"}: file not found']


def test_paper_table2_reproduces_the_force_scenario_check(tmp_path, capsys):
    out = tmp_path / 's.json'
    assert main(['simulate', '--config', os.path.join(ROOT, 'config/paper_myvi.yaml'),
                 '--parameters', 'table2', '--csv', str(tmp_path / 's.csv'), '--json',
                 str(out)]) == 0
    res = json.loads(out.read_text())
    assert abs(res['peak_body_accel_mps2'] - 38.5) < 0.1
    assert abs(res['max_deformation_m'] - 1.57) < 0.01
    assert main(['simulate', '--parameters', str(tmp_path / 'none.json'), '--csv',
                 str(tmp_path / 'x.csv')]) == 2
    assert 'none.json: file not found' in capsys.readouterr().err


# --- issue 8: the house format everywhere, valid input accepted, limits named ----------------

@pytest.mark.parametrize('argv, words', [
    (['study', '--seeds', '100000000000'], '--seeds: must be 1 to 10000'),
    (['campaign', '--seeds', '100000000000'], '--seeds: must be 1 to 10000'),
    (['study', '--scheduler', 'garbage', '--seeds', '1'], '--scheduler: cannot reach garbage'),
    (['study', '--scheduler', 'tcp://[::1', '--seeds', '1'], '--scheduler: cannot reach'),
    (['study', '--seeds', '1', '--ni', '0'], 'pso.iterations'),
    (['study', '--seeds', '1', '--np', '-4'], 'pso.particles'),
    (['study', '--seeds', '1', '--iw', 'nan'], 'pso.inertia'),
    (['study', '--seeds', '1', '--first-seed', '-5'], 'pso.seed'),
    (['diagnose', '--substeps', '100000000', '--particles', '2', '--iterations', '1'],
     'substeps: 100000000 substeps of'),
])
def test_hostile_arguments_are_one_line_before_any_work(tmp_path, capsys, monkeypatch, argv,
                                                        words):
    monkeypatch.chdir(tmp_path)
    if argv[0] == 'campaign':
        argv = argv + ['--acd', str(bundled_acd_path())]
    code, err = _run(capsys, argv + ['--out', str(tmp_path / 'out')] if argv[0] != 'diagnose'
                     else argv + ['--quiet'])
    errors = [line for line in err if line.startswith('mkm: error:')]  # info lines aside
    assert code == 2 and len(errors) == 1 and words in errors[0], err
    assert not any('Traceback' in line for line in err)
    assert not list(tmp_path.rglob('*.*')), 'no output before the inputs are checked'


@pytest.mark.parametrize('argv, option', [
    (['fit', '--json', ''], '--json'), (['fit', '--acd', ''], '--acd'),
    (['fit', '--config', ''], '--config'), (['simulate', '--csv', ''], '--csv'),
    (['diagnose', '--report', ''], '--report'), (['compare', ''], 'RUN.mcap'),
    (['recover', 'in.mcap', ''], 'OUT.mcap'), (['study', '--out', ''], '--out'),
])
def test_an_empty_file_name_is_refused_not_defaulted(tmp_path, capsys, monkeypatch, argv,
                                                     option):
    # an unset shell variable ("--json $OUT"): the run must not go on with a default
    monkeypatch.chdir(tmp_path)
    code, err = _run(capsys, argv)
    assert code == 2 and err == [f'mkm: error: {option}: empty file name; give one, or leave '
                                 'the option out for its default'], err
    assert not list(tmp_path.iterdir())


def test_parameters_json_nested_too_deeply_is_one_line(tmp_path, capsys):
    deep = tmp_path / 'deep.json'
    deep.write_text('{"parameters": ' + '[' * 3000 + ']' * 3000 + '}')
    code, err = _run(capsys, ['simulate', '--parameters', str(deep), '--csv',
                              str(tmp_path / 'o.csv')])
    errors = [line for line in err if line.startswith('mkm: error:')]
    assert code == 2 and len(errors) == 1 and 'nested too deeply' in errors[0], err
    assert not (tmp_path / 'o.csv').exists()


@pytest.mark.parametrize('argv, words', [
    (['fit', '--particles', 'ten'], "--particles: invalid int value: 'ten' (see mkm fit --help)"),
    (['fit', '--bogus'], 'unrecognized arguments: --bogus'),
    (['fitt'], "invalid choice: 'fitt'"),
    ([], 'the following arguments are required: VERB'),
    (['simulate'], 'the following arguments are required: --csv'),
])
def test_argparse_errors_are_one_line(capsys, argv, words):
    code, err = _run(capsys, argv)
    assert code == 2 and err == [f'mkm: error: {err[0][len("mkm: error: "):]}']
    assert words in err[0]


def test_scientific_notation_is_a_number_in_set_and_in_yaml(tmp_path, capsys):
    out = tmp_path / 's.json'
    assert main(['simulate', '--set', 'k1=1e5', '--set', 'bounds.k_min=[1e4]', '--csv',
                 str(tmp_path / 's.csv'), '--json', str(out)]) == 0
    assert json.loads(out.read_text())['parameters']['k1'] == 1e5
    cfg = tmp_path / 'c.yaml'
    cfg.write_text('/**:\n  ros__parameters:\n    k2: 2e5\n    c2: 3E+3\n')
    assert main(['simulate', '--config', str(cfg), '--csv', str(tmp_path / 's.csv'),
                 '--json', str(out)]) == 0
    params = json.loads(out.read_text())['parameters']
    assert (params['k2'], params['c2']) == (2e5, 3e3)
    assert main(['simulate', '--set', 'k1=nan', '--csv', str(tmp_path / 's.csv')]) == 2


YAML_FAULTS = {
    'alias bomb': ('a: &a [1,1,1,1,1,1,1,1,1]\n' + ''.join(
        f'{c}: &{c} [{",".join([f"*{p}"] * 9)}]\n' for p, c in zip('abcdefg', 'bcdefgh')),
        'YAML aliases are expanded'),
    'binary': (bytes(range(256)) * 8, 'is not UTF-8 text'),
    'params list': ('/**:\n  ros__parameters: [1, 2]\n', 'must be a mapping of names'),
    'deep': ('[' * 3000 + ']' * 3000, 'nested too deeply'),
    'a value of a bad type': ('/**:\n  ros__parameters:\n    k1: [{a: 1}]\n', 'parameter k1 must'),
    'too large': ('#' * (2 << 20), 'larger than the limit of 1 MiB'),
    'a key twice': ('/**:\n  ros__parameters:\n    k1: 1.0\n    k1: 2.0\n',
                    "line 4: key 'k1' given again (first on line 3)"),
    'a node twice': ('/**:\n  ros__parameters:\n    k1: 1.0\n/**:\n  ros__parameters:\n'
                     '    k2: 2.0\n', "line 4: key '/**' given again (first on line 1)"),
    'a key twice on one line': ('/**:\n  ros__parameters:\n    pso: {particles: 4, particles: 5}'
                                '\n', "line 3: key 'particles' given again (first on line 3)"),
}


def test_a_key_overriding_a_merged_one_is_no_repeat(tmp_path, capsys):
    # YAML merge keys (<<): a mapping may override what it merges, also when it is itself
    # merged elsewhere (PyYAML then copies the merged keys into it)
    cfg = tmp_path / 'c.yaml'
    cfg.write_text('/**:\n  ros__parameters:\n    pso: &pso\n      <<: {particles: 40, '
                   'iterations: 80}\n      particles: 4\n      iterations: 2\n'
                   'quick:\n  <<: *pso\n')
    out = tmp_path / 'f.json'
    code, err = _run(capsys, ['fit', '--config', str(cfg), '--quiet', '--json', str(out)])
    assert code == 0, err
    assert json.loads(out.read_text())['pso']['particles'] == 4


@pytest.mark.parametrize('case', sorted(YAML_FAULTS))
def test_bad_config_files_give_one_line(tmp_path, capsys, case):
    text, words = YAML_FAULTS[case]
    cfg = tmp_path / 'c.yaml'
    cfg.write_bytes(text if isinstance(text, bytes) else text.encode())
    code, err = _run(capsys, ['fit', '--config', str(cfg), '--quiet'])
    assert code == 2 and len(err) == 1 and words in err[0], err


def test_a_record_longer_than_a_crash_is_refused_unless_asked_for(tmp_path, capsys):
    t = np.arange(-10.0, 300.0, 1.0)  # written in ms: a 0.3 s pulse that looks like 300 s
    a = np.where((t >= 0) & (t < 100), -150.0 * np.sin(np.pi * np.clip(t, 0, 100) / 100), 0.0)
    rows = [f'{ti:g},{ai:.6f}' for ti, ai in zip(t, a)]
    code, err = _run(capsys, ['fit', '--acd', _acd(tmp_path / 'ms.csv', rows=rows,
                                                   header='time_s,accel_mps2'), '--quiet'])
    assert code == 2 and len(err) == 1
    assert 'runs to t = 299 s, longer than the 2 s of scenario.max_duration_s' in err[0]
    assert 'time written in ms? (299 ms = 0.299 s)' in err[0]
    t = np.arange(-0.01, 3.0, 1e-3)  # a genuinely long record: allowed on request
    a = np.where((t >= 0) & (t < 0.1), -150.0 * np.sin(np.pi * np.clip(t, 0, 0.1) / 0.1), 0.0)
    long = _acd(tmp_path / 'long.csv', rows=[f'{ti:.4f},{ai:.6f}' for ti, ai in zip(t, a)],
                header='time_s,accel_mps2')
    tiny = ['--particles', '2', '--iterations', '1', '--quiet']
    assert main(['fit', '--acd', long] + tiny) == 2
    assert main(['fit', '--acd', long, '--set', 'scenario.max_duration_s=3.5'] + tiny) == 0
    assert main(['fit', '--acd', long, '--set', 'objective.window_end_s=0.3'] + tiny) == 0


def test_json_outputs_are_strict(tmp_path, capsys):
    out = tmp_path / 'fit.json'  # this pulse never rebounds: a % error against 0 is undefined
    assert main(['fit', '--acd', _acd(tmp_path / 'a.csv'), '--particles', '4', '--iterations',
                 '2', '--json', str(out), '--quiet']) == 0
    res = json.loads(out.read_text(), parse_constant=lambda c: pytest.fail(f'{c} in the JSON'))
    assert res['metrics']['pulse']['rebound_speed_mps']['data'] == 0.0


def _mount_tmpfs(folder, options):
    folder.mkdir()
    ok = subprocess.run(['mount', '-t', 'tmpfs', '-o', options, 'none', str(folder)],
                        capture_output=True).returncode == 0
    if not ok:
        pytest.skip('cannot mount a tmpfs here (needs root)')


@pytest.mark.parametrize('fault', ['read-only', 'full'])
def test_plots_on_a_read_only_or_full_file_system(tmp_path, capsys, fault):
    fs = tmp_path / 'fs'
    _mount_tmpfs(fs, 'ro,size=1m' if fault == 'read-only' else 'size=200k')
    try:
        if fault == 'full':  # leave less room than the plots need
            (fs / 'filler').write_bytes(b'x' * (180 << 10))
        code, err = _run(capsys, ['fit', '--acd', _acd(tmp_path / 'a.csv'), '--particles', '2',
                                  '--iterations', '1', '--json', str(fs / 'f.json'), '--quiet'])
        words = 'not writable' if fault == 'read-only' else 'No space left on device'
        errors = [ln for ln in err if ln.startswith('mkm: error: ')]
        assert code == 2 and errors == err[-1:] and words in err[-1], err
        assert sorted(p.name for p in fs.iterdir()) == ([] if fault == 'read-only'
                                                        else ['filler'])
    finally:
        subprocess.run(['umount', str(fs)], check=True)


def test_plots_naming_an_existing_file_or_folder(tmp_path, capsys):
    acd = _acd(tmp_path / 'a.csv')
    (tmp_path / 'file').write_text('keep')
    code, err = _run(capsys, ['fit', '--acd', acd, '--plots', str(tmp_path / 'file'), '--quiet'])
    assert code == 2 and len(err) == 1 and 'exists and is not a folder' in err[0]
    (tmp_path / 'p').mkdir()
    (tmp_path / 'p' / 'fit_acceleration.png').mkdir()
    code, err = _run(capsys, ['fit', '--acd', acd, '--plots', str(tmp_path / 'p'), '--quiet'])
    assert code == 2 and len(err) == 1 and 'names a folder, not a regular file' in err[0]
    assert (tmp_path / 'file').read_text() == 'keep'


def test_every_error_path_of_a_real_process_is_one_line(tmp_path):
    env = dict(os.environ, PYTHONPATH=ROOT)
    (tmp_path / 'r.mcap').write_bytes(b'\x89MCAP0\r\n' + bytes(range(256)) * 4)
    for argv in (['fit', '--particles', 'ten'], ['compare', str(tmp_path / 'r.mcap')],
                 ['simulate', '--csv', '/dev/null']):
        p = subprocess.run([sys.executable, '-m', 'mkm_ros', *argv], capture_output=True,
                           text=True, env=env, timeout=60)
        lines = p.stderr.strip().splitlines()
        assert p.returncode == 2 and len(lines) == 1 and lines[0].startswith('mkm: error: ')
