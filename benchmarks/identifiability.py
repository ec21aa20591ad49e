"""Which chain parameters does the bundled NHTSA test determine, and what the barrier force adds.

Fits the bundled test (default barrier config, paper PSO budget + polish) with three
objectives: body acceleration only; + barrier force; + barrier force + engine acceleration;
each over --seeds PSO seeds. Prints per case and parameter the predicted 95 % interval width
(decades, from the Jacobian with N_eff; ``fitting.identify``) at the best seed's optimum, the
spread (max - min, decades) of the polished values over the seeds, and the count of
undetermined parameters (interval wider than a decade or on a bound). Writes the README figure
(--figure, default docs/identifiability.png).
Run: .venv/bin/python benchmarks/identifiability.py [--seeds 5] [--figure PATH]
"""
from __future__ import annotations

import argparse
import warnings
from pathlib import Path

import numpy as np

from mkm_ros.config import default_config_path, load_settings
from mkm_ros.data.load import load_acd
from mkm_ros.fitting.fit import fit
from mkm_ros.fitting.problem import build_problem
from mkm_ros.reporting.fit_plots import identifiability_figure
from mkm_ros.reporting.output import Outputs

CASES = {'body acceleration': {'objective.weights.barrier_force': 0.0},
         '+ barrier force': {'objective.weights.barrier_force': 1.0},
         '+ barrier force + engine': {'objective.weights.barrier_force': 1.0,
                                      'objective.weights.engine_accel': 1.0}}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--seeds', type=int, default=5)
    ap.add_argument('--figure', default=str(Path(__file__).resolve().parent.parent / 'docs'
                                            / 'identifiability.png'))
    args = ap.parse_args()
    warnings.simplefilter('ignore')
    acd = load_acd()
    idents = {}
    for label, over in CASES.items():
        fits = []
        for seed in range(1, args.seeds + 1):
            problem = build_problem(load_settings(default_config_path(),
                                                  dict(over, **{'pso.seed': seed})), acd)
            fits.append(fit(problem))
        best = min(fits, key=lambda r: r.error)
        ident = best.identifiability
        idents[label] = ident
        values = np.log10([[r.parameters[n] for n in problem.names] for r in fits])
        spread = values.max(axis=0) - values.min(axis=0)
        errors = [r.error for r in fits]
        body = [r.metrics['body_accel_rmse_mps2'] for r in fits]
        print(f'== {label}: error {min(errors):.3f}..{max(errors):.3f} m/s² over {args.seeds} '
              f'seeds (body RMSE {min(body):.3f}..{max(body):.3f}); undetermined '
              f'{len(ident.undetermined)} of {len(ident.parameters)}: '
              f'{", ".join(ident.undetermined) or "none"}; N_eff '
              + ', '.join(f'{k} {v:.1f}' for k, v in ident.n_eff.items()))
        print(f"   {'param':<6}{'value':>12}{'95% width':>12}{'seed spread':>13}  reason")
        for p, s in zip(ident.parameters, spread):
            width = f'{p.width_decades:.3g}' if p.width_decades < 1e3 else '>1e3'
            print(f'   {p.name:<6}{p.value:12.4g}{width:>12}{s:13.3f}  {p.reason}')
    out = Outputs()
    path = Path(args.figure)
    path.parent.mkdir(parents=True, exist_ok=True)
    out.claim(path, '--figure')
    out.add_figure(path, identifiability_figure(idents))
    for f in out.commit():
        print(f'wrote {f}')


if __name__ == '__main__':
    main()
