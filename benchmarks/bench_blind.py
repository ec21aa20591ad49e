"""Benchmark: ``mkm diagnose`` on every blind case (test/blind) over seeds, scored.

For each seed and case it writes the case's ACD CSV, runs ``mkm diagnose --acd CSV --json OUT
--quiet`` in-process (the CLI's main, the default budget) and scores the JSON with
test/blind/score.py. Prints a table case x seed of verdicts and names (a '*' marks a wrong
one), per seed the score against issue 10's target (>= 90 % right, every null none_needed, no
outside-library case explained with a wrong name) and the time per case (generation and
diagnosis). Measured on a shared machine, the times are noisy.

Beside each verdict: the before's RMSE over the RMS of the noise the case added (t >= 0, from
the generator's own record). A library case at or below 1 is marked *absorbed*: the linear chain
fits the data as closely as the truth itself does, so the chain family's freedom has taken the
effect in; a diagnostic, not a proof that no method could see it (the nulls' own ratios, 0.8-1.0,
show the chain fitting part of the noise). A library or outside run is *undetectable* when even
an effect of one parameter that brought the before down to that noise would fail the diagnosis'
own rules there (diagnosis.judge: a gain of MIN_GAIN, a BIC change of MAX_DELTA_BIC on the run's
N_eff): an effect that fits the truth exactly cannot be accepted there (one that also takes in
part of the noise still can), and an outside run looks to the rules like a null. The summary
adds the score of the other runs (not absorbed; detectable) beside the strict one, which stays
the headline.

With ``--load-cells`` every case's record also carries the summed force of a load-cell wall
(``barrier_force_N``, through the same acquisition chain, test/blind/acquire.py), as NHTSA
full-frontal tests do, and the diagnosis fits them beside the body acceleration (its default
wherever a record has load cells); ``--set NAME=VALUE`` is passed to ``mkm diagnose`` (e.g.
``--set objective.weights.barrier_force=0`` holds them out instead).

    PYTHONPATH=. .venv/bin/python benchmarks/bench_blind.py [--seeds 1 2 3] [--cases a b]
        [--load-cells] [--set NAME=VALUE ...]
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import statistics
import sys
import tempfile
import time
import warnings
from contextlib import redirect_stderr, redirect_stdout
from io import StringIO
from pathlib import Path
from types import SimpleNamespace

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path[:0] = [str(ROOT), str(ROOT / 'test')]

from blind import acquire, cases, score  # noqa: E402
from mkm_ros.cli.main import main as mkm  # noqa: E402
from mkm_ros.diagnosis.judge import MAX_DELTA_BIC, MIN_GAIN, compare  # noqa: E402

TARGET_RIGHT = 0.90


def diagnose(csv: Path, out: Path, extra=()) -> tuple[dict | None, int]:
    """``mkm diagnose`` in-process, quiet: (its JSON or None, exit code)."""
    out.unlink(missing_ok=True)  # never read a JSON an earlier run left
    with redirect_stdout(StringIO()), redirect_stderr(StringIO()), warnings.catch_warnings():
        warnings.simplefilter('ignore')
        code = mkm(['diagnose', '--acd', str(csv), '--json', str(out), '--quiet', *extra])
    return (json.loads(out.read_text()) if out.exists() else None), code


def verdict(result: dict | None) -> str:
    """Status and identified effects of a diagnosis JSON, as one string."""
    if result is None:
        return 'no JSON'
    return ' '.join([result['status']] + list(result.get('identified_effects') or []))


def perturbed(case, seed: int, csv: Path, folder: Path, said: str, more=()) -> list[str]:
    """Re-diagnose with v0, the mass or the PSO seed changed; the variants whose verdict differs.

    Issue 10: perturbing v0 or the mass by 0.1 % or changing the seed must not change the
    identified effect (test/blind/acquire.py's PERTURBATIONS).
    """
    flips = []
    for label, tag, path, extra in acquire.perturbations(csv, folder):
        got = verdict(diagnose(path, folder / f'{case.name}_{seed}_{tag}.json',
                               [*more, *extra])[0])
        if got != said:
            flips.append(f'{label}: {got}')
    return flips


def run_case(case, seed: int, folder: Path, perturb: bool = False, extra=()) -> dict:
    """Generate, diagnose and score one case; {right, said, gen_s, diag_s, ...}.

    extra: more ``mkm diagnose`` arguments.
    """
    csv, out = folder / f'{case.name}_{seed}.csv', folder / f'{case.name}_{seed}.json'
    t0 = time.perf_counter()
    made = cases.generate(case, seed, csv)
    built, rec = made['built'], made['record']
    t1 = time.perf_counter()
    result, code = diagnose(csv, out, extra)
    t2 = time.perf_counter()
    right, said = score.judge(case, built.tolerances, result, code)
    flips = perturbed(case, seed, csv, folder, verdict(result), extra) if perturb else None
    error = None if result is None else result['baseline']['error']
    noise = float(np.sqrt(np.mean(rec['noise_mps2'][rec['t_s'] >= 0.0] ** 2)))
    n_eff = None if result is None else (result.get('residual_before') or {}).get('n_eff')
    effect = case.kind in ('library', 'outside')
    return {'right': right, 'said': said, 'gen_s': t1 - t0, 'diag_s': t2 - t1,
            'error': error, 'noise': noise, 'flips': flips,
            'visible': case.kind != 'library' or error is None or error > noise,
            'detectable': not effect or detectable(error, noise, n_eff)}


def detectable(error, noise: float, n_eff) -> bool:
    """Whether an effect of one parameter bringing ``error`` down to ``noise`` passes the rules.

    The diagnosis accepts an effect that gains MIN_GAIN and changes the BIC on N_eff by
    MAX_DELTA_BIC or less (judge.compare, the diagnosis' own figures); the best any effect can
    do is fit the truth, leaving the added noise. Unknown figures (no JSON) count as
    detectable: the run is judged as it is.
    """
    if error is None or not n_eff or error <= 0:
        return True
    best = SimpleNamespace(error=min(noise, error), n_extra=1)
    gain, dbic = compare(best, SimpleNamespace(error=error, n_extra=0), n_eff)
    return gain >= MIN_GAIN and dbic <= MAX_DELTA_BIC


def summary(rows: dict, seeds, chosen) -> list[str]:
    """Per seed: right / total, the nulls, the outside cases, against the target."""
    lines = []
    for seed in seeds:
        got = {c.name: rows[c.name, seed] for c in chosen}
        right = sum(r['right'] for r in got.values())
        nulls = [c for c in chosen if c.kind == 'null']
        outside = [c for c in chosen if c.kind == 'outside']
        nulls_ok = sum(got[c.name]['right'] for c in nulls)
        out_ok = sum(got[c.name]['right'] for c in outside)
        met = (right >= TARGET_RIGHT * len(chosen) and nulls_ok == len(nulls)
               and out_ok == len(outside))
        seen = [c for c in chosen if got[c.name]['visible']]
        seen_ok = sum(got[c.name]['right'] for c in seen)
        can = [c for c in chosen if got[c.name]['detectable']]
        can_ok = sum(got[c.name]['right'] for c in can)
        lines.append(f'seed {seed}: {right}/{len(chosen)} right ({100 * right / len(chosen):.0f} '
                     f'%, target >= {100 * TARGET_RIGHT:.0f} %); nulls none_needed {nulls_ok}/'
                     f'{len(nulls)}; outside cases honest {out_ok}/{len(outside)}: target '
                     f'{"met" if met else "NOT met"}; without the library runs the chain absorbs '
                     f'{seen_ok}/{len(seen)} right ({len(chosen) - len(seen)} absorbed); '
                     f'detectable runs {can_ok}/{len(can)} right ({len(chosen) - len(can)} '
                     'undetectable)')
    return lines


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--seeds', type=int, nargs='+', default=[1, 2, 3])
    ap.add_argument('--cases', nargs='+', help='case names (default: all)')
    ap.add_argument('--keep', metavar='DIR', help='keep the CSVs and JSONs in DIR')
    ap.add_argument('--perturb', action='store_true',
                    help='also diagnose each case with v0 +0.1 %%, the mass -0.1 %% and PSO '
                         'seed 2 and report every verdict that changes (4x the time)')
    ap.add_argument('--load-cells', action='store_true',
                    help="every record also carries a load-cell wall's barrier_force_N")
    ap.add_argument('--set', action='append', default=[], metavar='NAME=VALUE',
                    help='passed to mkm diagnose (repeatable)')
    args = ap.parse_args()
    chosen = [dataclasses.replace(c, with_force=args.load_cells) for c in cases.CASES
              if not args.cases or c.name in args.cases]
    extra = [a for pair in args.set for a in ('--set', pair)]
    rows = {}
    with tempfile.TemporaryDirectory(prefix='mkm-blind-') as tmp:
        folder = Path(args.keep or tmp)
        folder.mkdir(parents=True, exist_ok=True)
        for seed in args.seeds:
            for case in chosen:
                rows[case.name, seed] = r = run_case(case, seed, folder, args.perturb, extra)
                ratio = ('' if r['error'] is None
                         else f'; before/noise {r["error"] / r["noise"]:.2f}')
                print(f'seed {seed} {case.name:<22} {"ok " if r["right"] else "BAD"} '
                      f'{r["said"]} ({r["gen_s"]:.1f} + {r["diag_s"]:.1f} s{ratio}'
                      f'{"" if r["visible"] else ", absorbed"}'
                      f'{"" if r["detectable"] else ", undetectable"})', flush=True)
                if r['flips']:
                    print(f'    verdict changes with {"; ".join(r["flips"])}', flush=True)
    width = max(len(c.name) for c in chosen)
    print()
    print(f'{"case":<{width}} | ' + ' | '.join(f'seed {s}' for s in args.seeds) + ' | s/case')
    for case in chosen:
        cells = [('' if rows[case.name, s]['right'] else '* ') + rows[case.name, s]['said']
                 for s in args.seeds]
        secs = statistics.median(rows[case.name, s]['gen_s'] + rows[case.name, s]['diag_s']
                                 for s in args.seeds)
        print(f'{case.name:<{width}} | ' + ' | '.join(cells) + f' | {secs:.1f}')
    print()
    for line in summary(rows, args.seeds, chosen):
        print(line)
    if args.perturb:
        flipped = [f'{name} (seed {seed})' for (name, seed), r in rows.items() if r['flips']]
        print(f'perturbations (v0 +0.1 %, mass -0.1 %, PSO seed 2): the verdict of '
              f'{len(rows) - len(flipped)}/{len(rows)} runs stays; changes: '
              + (', '.join(flipped) or 'none'))
    wrong = [r for r in rows.values() if not r['right']]
    print(f'wrong runs: {len(wrong)} of {len(rows)}, {sum(not r["detectable"] for r in wrong)} '
          'of them undetectable (an effect fitting the truth exactly fails the rules there)')
    total = [r['gen_s'] + r['diag_s'] for r in rows.values()]
    print(f'time per case: median {statistics.median(total):.1f} s, max {max(total):.1f} s '
          f'(generation median {statistics.median(r["gen_s"] for r in rows.values()):.1f} s)')
    return 0


if __name__ == '__main__':
    sys.exit(main())
