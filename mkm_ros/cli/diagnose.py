"""Find the physical effect the linear Kelvin chain lacks, from the residual of its fit.

Fits the chain (as `mkm fit`) and polishes it, measures the floor the data allow (redundant
sensors, else the pre-trigger record), analyses the residual, refits the chain extended by each
effect of the library, and accepts an effect only when it lowers the error (the objective: the
body acceleration, with the summed load cells where the record has them) by >= 10 % and the BIC
on the effective sample size by >= 10 without worsening the held-out signals. Prints the
verdict; --json writes every number, --report DIR a Markdown report with PNG plots. Records too
short to judge end with status insufficient_data and exit 2 (the JSON is still written).
"""
from __future__ import annotations

import tempfile
from pathlib import Path

from mkm_ros.cli.common import (add_config_arguments, outputs_from_args, problem_from_args,
                                progress_bar, settings_from_args)
from mkm_ros.diagnosis import DEFAULT_SUBSTEPS, run_diagnosis
from mkm_ros.errors import InputError
from mkm_ros.reporting.diagnosis import REPORT_FILES, summary_lines, write_report
from mkm_ros.reporting.progress import info


def add_arguments(p) -> None:
    add_config_arguments(p, pso=True)
    p.add_argument('--json', metavar='OUT', help='write the diagnosis as JSON')
    p.add_argument('--report', metavar='DIR', help='write diagnosis.md and PNG plots to DIR '
                   '(created if missing)')
    p.add_argument('--substeps', type=int, default=DEFAULT_SUBSTEPS,
                   help=f'integrator substeps per output step for the force laws '
                        f'(default {DEFAULT_SUBSTEPS})')
    p.add_argument('--quiet', action='store_true', help='no progress bar')


def _stage_report(out, result, folder: Path) -> None:
    """Render the report in a private temporary folder, then stage its files for folder."""
    with tempfile.TemporaryDirectory(prefix='mkm-report-') as tmp:
        for f in write_report(result, tmp):
            out.add_bytes(folder / Path(f).name, Path(f).read_bytes(), '--report')


def run(args) -> int:
    if args.substeps < 1:
        raise InputError(f'--substeps: must be >= 1 (got {args.substeps})')
    settings = settings_from_args(args)
    out = outputs_from_args(args, settings)
    json_path = out.claim(args.json, '--json') if args.json else None
    report = out.claim_folder(args.report, '--report') if args.report else None
    for name in REPORT_FILES if report is not None else ():
        out.claim(report / name, '--report', create_folders=True)
    problem = problem_from_args(args, settings)
    bars = {}

    def progress(stage, it, total):
        if stage not in bars:
            for bar in bars.values():
                bar.close()
            bars.clear()
            bars[stage] = progress_bar(f'{stage:<22}', total, args.quiet)
        bars[stage].update(it)

    result = run_diagnosis(problem, substeps=args.substeps, progress=progress)
    for bar in bars.values():
        bar.close()
    for line in summary_lines(result):
        print(line)
    if report is not None:
        _stage_report(out, result, report)
    if json_path is not None:
        out.add_json(json_path, result.to_json())
    for f in out.commit():
        info(f'wrote {f}')
    if result.status == 'insufficient_data':
        raise InputError(result.message)
    return 0
