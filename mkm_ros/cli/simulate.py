"""Simulate the chain with the config's (or --set) k and c; write per-mass states to CSV.

Columns: t_s, then x_m, v_mps, a_mps2 of every mass (x1_m, v1_mps, a1_mps2, ..., x7_m, ...),
then deformation_m (the crush: body travel x1 in the barrier scenario, as integrating the body
accelerometer measures it; x1 - x7 in the force scenario). SAE X forward: the body
acceleration is negative while it decelerates. Displacements are from each mass's start.
"""
from __future__ import annotations

import json

import numpy as np

from mkm_ros.cli.common import (add_config_arguments, outputs_from_args, problem_from_args,
                                settings_from_args)
from mkm_ros.config import check_kc
from mkm_ros.errors import InputError
from mkm_ros.files import CONFIG_LIMIT, read_text
from mkm_ros.model.chain import PAPER_C_INIT, PAPER_C_OPT, PAPER_K_INIT, PAPER_K_OPT
from mkm_ros.reporting.progress import info

PAPER_TABLES = ('table1', 'table2')


def add_arguments(p) -> None:
    add_config_arguments(p)
    p.add_argument('--csv', required=True, metavar='OUT', help='CSV file to write')
    p.add_argument('--json', metavar='PATH', help='also write a JSON summary')
    p.add_argument('--parameters', metavar='SRC', help="k and c to simulate: 'table1' or "
                   "'table2' (the seed paper's initial / optimised values) or the JSON of a "
                   "`mkm fit` run; --set still overrides single values")


def _parameters(src: str, problem) -> np.ndarray:
    """Parameter vector from a named paper table or a fit JSON ({"parameters": {...}})."""
    if src in PAPER_TABLES:
        if problem.chain.n_elements != len(PAPER_K_INIT):
            raise InputError(f'--parameters {src}: the paper tables are for 7 masses')
        k, c = (PAPER_K_INIT, PAPER_C_INIT) if src == 'table1' else (PAPER_K_OPT, PAPER_C_OPT)
        return np.array(k + c, dtype=float)
    text = read_text(src, '--parameters JSON', CONFIG_LIMIT)
    try:
        params = json.loads(text, parse_constant=_no_constant)['parameters']
        return np.array([check_kc(n, params[n]) for n in problem.names])
    except RecursionError:
        raise InputError(f'{src}: JSON nested too deeply to be the JSON of `mkm fit`') from None
    except (ValueError, KeyError, TypeError) as exc:
        if isinstance(exc, InputError):
            raise InputError(f'{src}: {exc}') from None
        raise InputError(f'{src}: expected the JSON of `mkm fit` with a "parameters" object '
                         f'holding {", ".join(problem.names)}') from None


def _no_constant(name: str):
    raise ValueError(f'{name} is not a number')


def run(args) -> int:
    settings = settings_from_args(args)
    read = [] if args.parameters in (None, *PAPER_TABLES) else [('--parameters', args.parameters)]
    out = outputs_from_args(args, settings, read)
    csv_path = out.claim(args.csv, '--csv')
    json_path = out.claim(args.json, '--json') if args.json else None
    problem = problem_from_args(args, settings)
    x = problem.x_init
    if args.parameters:
        x = _parameters(args.parameters, problem)
        for item in args.set:  # --set still wins over the file
            name = item.split('=', 1)[0].strip()
            if name in problem.names:
                x[problem.names.index(name)] = problem.x_init[problem.names.index(name)]
    sim = problem.simulate(x)
    if not sim.stable[0]:
        raise InputError('parameters: the simulation is unstable for these k and c')
    comments = ['mkm simulate: ' + ', '.join(f'{k}={v:.6g}'
                                             for k, v in problem.parameters(x).items()),
                f'scenario: {problem.scenario.kind}, masses_kg: '
                + ' '.join(f'{m:.6g}' for m in problem.chain.masses_kg)]
    out.add_text(csv_path, sim.csv_text(0, comments))
    peak = float(np.abs(sim.body_accel_mps2[0]).max())
    if json_path is not None:
        out.add_json(json_path, {'parameters': problem.parameters(x),
                                 'scenario': problem.scenario.kind, 'peak_body_accel_mps2': peak,
                                 'max_deformation_m': float(sim.deformation_m[0].max()),
                                 'peak_front_accel_mps2': float(np.abs(sim.a[0, :, -1]).max())})
    out.commit()
    info(f'wrote {csv_path} ({sim.t_s.size} samples); peak body acceleration {peak:.2f} m/s², '
         f'largest deformation {sim.deformation_m[0].max():.3f} m')
    if json_path is not None:
        info(f'wrote {json_path}')
    return 0
