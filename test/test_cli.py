"""The `mkm` command line: outputs of simulate and fit, and one clear line for every bad input."""
import json
import os
import subprocess
import sys

import numpy as np
import pytest

from mkm_ros.cli.main import main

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
    assert sorted(res['parameters']) == sorted([f'k{i}' for i in range(1, 7)] + [f'c{i}' for i in range(1, 7)])
    assert len(res['history']) == 6 and res['history'][-1] == res['pso_error']
    assert res['error'] <= res['pso_error']  # the polish never loses
    assert set(res['metrics']['iso18571']) >= {'corridor', 'phase', 'magnitude', 'slope', 'overall'}
    for name in ('fit_acceleration.png', 'fit_deformation.png', 'fit_convergence.png'):
        assert (tmp_path / name).stat().st_size > 1000


BAD_ACD = {
    'missing file': (lambda p: str(p / 'nope.csv'), 'not found'),
    'empty file': (lambda p: (p / 'e.csv').write_text('') or str(p / 'e.csv'), 'empty'),
    'missing column': (lambda p: _acd(p / 'a.csv', header='time_s,deformation_m'), 'accel'),
    'wrong column': (lambda p: _acd(p / 'a.csv', header='t,accel_mps2,deformation_m'), 'time_s'),
    'non-numeric': (lambda p: _acd(p / 'a.csv', rows=['0.0,abc,0.0'] * 60), 'number'),
    'nan value': (lambda p: _acd(p / 'a.csv', rows=[f'{i * 1e-3},nan,0' for i in range(60)]), 'nan'),
    'time not increasing': (lambda p: _acd(p / 'a.csv', rows=[f'{(i % 30) * 1e-3},-1,0' for i in range(60)]),
                            'increasing'),
    'too few samples': (lambda p: _acd(p / 'a.csv', rows=[f'{i * 1e-3},-1,0' for i in range(20)]), '50'),
    'wrong sign': (lambda p: _acd(p / 'a.csv', rows=[f'{i * 1e-3},50,0' for i in range(100)]), 'sign'),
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
    'negative mass': (['--set', 'model.masses_kg=[900, -1, 50, 180, 40, 45, 5]'], 'model.masses_kg'),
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
    code, err = _run(capsys, ['fit', '--acd', _acd(tmp_path / 'a.csv'), '--json', str(out), '--quiet']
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
                 '--parameters', 'table2', '--csv', str(tmp_path / 's.csv'), '--json', str(out)]) == 0
    res = json.loads(out.read_text())
    assert abs(res['peak_body_accel_mps2'] - 38.5) < 0.1 and abs(res['max_deformation_m'] - 1.57) < 0.01
    assert main(['simulate', '--parameters', str(tmp_path / 'none.json'), '--csv', str(tmp_path / 'x.csv')]) == 2
    assert 'none.json: file not found' in capsys.readouterr().err
