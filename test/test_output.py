"""Outputs never damage inputs (issue 8, data loss): every verb, every output option, every
input; special files are refused; the files of a command are written all or none."""
import errno
import hashlib
import json
import os
import shutil
import stat
import subprocess

import numpy as np
import pytest

from mkm_ros.cli.main import main
from mkm_ros.data.load import bundled_acd_path
from mkm_ros.errors import InputError
from mkm_ros.reporting import output
from mkm_ros.reporting.output import Outputs, json_text

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CONFIG = os.path.join(ROOT, 'config', 'barrier_nhtsa.yaml')
TINY = ['--particles', '4', '--iterations', '2', '--quiet']


def _acd(path):
    t = np.arange(-0.01, 0.15, 1e-3)
    a = np.where((t >= 0) & (t < 0.1), -150.0 * np.sin(np.pi * np.clip(t, 0, 0.1) / 0.1), 0.0)
    rows = [f'{ti:.4f},{ai:.6f}' for ti, ai in zip(t, a)]
    path.write_text('# impact_speed_mps: 15.0\n# test_mass_kg: 1500\ntime_s,accel_mps2\n'
                    + '\n'.join(rows) + '\n')
    return str(path)


def _digest(path):
    return hashlib.sha256(open(path, 'rb').read()).hexdigest()


def _refused(capsys, argv, protected, words='would overwrite the input'):
    before = {p: _digest(p) for p in protected}
    code = main(argv)
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2, err
    assert len(err) == 1 and err[0].startswith('mkm: error: ') and words in err[0], err
    assert {p: _digest(p) for p in protected} == before
    return err[0]


@pytest.fixture
def files(tmp_path):
    acd = _acd(tmp_path / 'a.csv')
    cfg = tmp_path / 'c.yaml'
    shutil.copy(CONFIG, cfg)
    fit_json = tmp_path / 'fit.json'
    fit_json.write_text(json.dumps({'parameters': {f'{n}{i}': 1e5 for n in 'kc'
                                                   for i in range(1, 7)}}))
    return {'acd': acd, 'cfg': str(cfg), 'params': str(fit_json), 'dir': tmp_path}


CASES = {  # (argv builder, protected inputs builder)
    'fit --json = --acd': lambda f: ['fit', '--acd', f['acd'], '--json', f['acd']],
    'fit --json = --config': lambda f: ['fit', '--config', f['cfg'], '--acd', f['acd'],
                                        '--json', f['cfg']],
    'simulate --csv = --acd': lambda f: ['simulate', '--acd', f['acd'], '--csv', f['acd']],
    'simulate --json = --config': lambda f: ['simulate', '--config', f['cfg'], '--csv',
                                             str(f['dir'] / 's.csv'), '--json', f['cfg']],
    'simulate --csv = --parameters': lambda f: ['simulate', '--parameters', f['params'],
                                                '--csv', f['params']],
    'diagnose --json = --acd': lambda f: ['diagnose', '--acd', f['acd'], '--json', f['acd']],
    'compare --json = RUN.mcap': lambda f: ['compare', f['acd'], '--json', f['acd']],
    'campaign --out = --acd': lambda f: ['campaign', '--acd', f['acd'], '--out',
                                         f['acd'][:-len('.csv')]],
}


@pytest.mark.parametrize('case', sorted(CASES))
def test_an_output_never_replaces_an_input(files, capsys, case):
    _refused(capsys, CASES[case](files) + ['--quiet'] * case.startswith(('fit', 'diag')),
             [files['acd'], files['cfg'], files['params']])


def test_plots_and_report_files_are_checked_too(files, capsys):
    plots = files['dir'] / 'plots'
    plots.mkdir()
    shutil.copy(files['acd'], plots / 'fit_convergence.png')
    _refused(capsys, ['fit', '--acd', str(plots / 'fit_convergence.png'), '--plots', str(plots)]
             + TINY, [plots / 'fit_convergence.png'])
    report = files['dir'] / 'rep'
    report.mkdir()
    shutil.copy(files['cfg'], report / 'diagnosis.md')
    _refused(capsys, ['diagnose', '--config', str(report / 'diagnosis.md'), '--acd', files['acd'],
                      '--report', str(report)] + TINY, [report / 'diagnosis.md'])
    study = files['dir'] / 'out' / 'study'
    study.mkdir(parents=True)
    shutil.copy(files['cfg'], study / 'study.md')  # scenario 'study' writes out/study/study.md
    _refused(capsys, ['study', '--config', str(study / 'study.md'), '--acd', files['acd'],
                      '--out', str(files['dir'] / 'out'), '--seeds', '1', '--quiet'],
             [study / 'study.md'])


def test_links_and_ev5_channel_files_are_inputs(files, capsys):
    hard = files['dir'] / 'hard.json'
    os.link(files['acd'], hard)
    soft = files['dir'] / 'soft.json'
    soft.symlink_to(files['acd'])
    for out in (hard, soft):
        _refused(capsys, ['fit', '--acd', files['acd'], '--json', str(out)] + TINY,
                 [files['acd']])
    ev5 = files['dir'] / 'ev5'
    ev5.mkdir()
    shutil.copy(bundled_acd_path(), ev5)
    shutil.copy(bundled_acd_path().with_suffix('.093'), ev5)
    _refused(capsys, ['fit', '--acd', str(ev5), '--json', str(ev5 / 'v10146.093')] + TINY,
             [ev5 / 'v10146.093', ev5 / 'v10146.EV5'])


def test_two_outputs_on_one_file_are_refused(files, capsys):
    out = str(files['dir'] / 'x.out')
    _refused(capsys, ['simulate', '--acd', files['acd'], '--csv', out, '--json', out],
             [files['acd']], 'named by both --csv and --json')
    assert not os.path.exists(out)


@pytest.mark.parametrize('kind', ['character device', 'pipe (FIFO)', 'folder'])
def test_special_files_are_never_replaced(files, capsys, kind):
    if kind == 'character device':
        target = '/dev/null'
    elif kind == 'pipe (FIFO)':
        target = str(files['dir'] / 'fifo')
        os.mkfifo(target)
    else:
        target = str(files['dir'])
    mode = os.stat(target).st_mode
    code = main(['fit', '--acd', files['acd'], '--json', target] + TINY)
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and f'names a {kind}, not a regular file' in err[0]
    assert os.stat(target).st_mode == mode  # still the same kind of file


def test_nothing_is_written_when_the_work_fails(files, capsys):
    bad = files['dir'] / 'bad.csv'
    bad.write_text('# impact_speed_mps: 15\ntime_s,accel_mps2\n0,1\n')
    before = sorted(os.listdir(files['dir']))
    assert main(['fit', '--acd', str(bad), '--json', str(files['dir'] / 'new' / 'f.json'),
                 '--plots', str(files['dir'] / 'plots')] + TINY) == 2
    assert sorted(os.listdir(files['dir'])) == before  # not even the plots folder


def test_a_failed_write_leaves_no_output_and_no_temporary_file(tmp_path, monkeypatch):
    real = output._write_temp
    calls = []

    def disk_full_on_second(target, data):
        calls.append(target)
        if len(calls) == 2:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return real(target, data)

    monkeypatch.setattr(output, '_write_temp', disk_full_on_second)
    out = Outputs()
    (tmp_path / 'old.json').write_text('old')
    for name in ('old.json', 'sub/deeper/b.png'):
        out.claim(tmp_path / name, '--json', create_folders=True)
        out.add_bytes(tmp_path / name, b'new')
    with pytest.raises(InputError, match='b.png: cannot write .No space left on device'):
        out.commit()
    assert sorted(p.name for p in tmp_path.iterdir()) == ['old.json']
    assert (tmp_path / 'old.json').read_text() == 'old'


def test_outputs_are_complete_regular_files_with_umask_permissions(tmp_path):
    out = Outputs([('--acd', tmp_path / 'in.csv')])
    out.claim(tmp_path / 'r.json', '--json')
    out.add_json(tmp_path / 'r.json', {'a': float('nan'), 'b': [np.float64(np.inf), 1.5],
                                       'c': np.arange(3)})
    assert out.commit() == [tmp_path / 'r.json']
    assert json.loads((tmp_path / 'r.json').read_text(),
                      parse_constant=lambda c: pytest.fail(c)) == {'a': None, 'b': [None, 1.5],
                                                                   'c': [0, 1, 2]}
    umask = os.umask(0)
    os.umask(umask)
    assert stat.S_IMODE(os.stat(tmp_path / 'r.json').st_mode) == 0o666 & ~umask
    with pytest.raises(InputError, match='would overwrite the input --acd'):
        Outputs([('--acd', tmp_path / 'in.csv')]).claim(tmp_path / 'in.csv', '--json')


def test_an_input_appearing_after_the_claim_is_still_refused(tmp_path):
    out = Outputs()
    out.claim(tmp_path / 'late.json', '--json')
    out.add_text(tmp_path / 'late.json', 'x')
    os.mkfifo(tmp_path / 'late.json')
    with pytest.raises(InputError, match='pipe'):
        out.commit()


def test_strict_json_text():
    assert json_text({'x': float('-inf')}) == '{\n  "x": null\n}\n'


def test_a_killed_writers_temporary_file_is_removed_by_the_next_commit(tmp_path):
    dead = subprocess.Popen(['true'])
    dead.wait()
    stale = tmp_path / f'.r.json.{dead.pid}.abc.tmp'
    alive = tmp_path / f'.r.json.{os.getpid()}.def.tmp'
    for p in (stale, alive):
        p.write_text('partial')
    out = Outputs()
    out.claim(tmp_path / 'r.json', '--json')
    out.add_json(tmp_path / 'r.json', {})
    out.commit()
    assert not stale.exists() and alive.exists()  # a live writer's file is left alone
