"""The optimizer's diagnosis: the fit diagnosed in-process, its before/after runs streamed.

With diagnose:=true the fit is diagnosed in the optimizer's process (the diagnosis' run_diagnosis
with the fit as its baseline, the budget of pso.*, diagnosis_substeps; its thousands of
candidate evaluations use the core's batch simulation, not the graph), the verdict is logged,
and the first simulator streams two runs at final_real_time_factor: kind 'baseline' (the fitted
k and c, linear chain) and kind 'extended' (the diagnosis' extended model: its k, c and
identified effects through the simulator's effects / effect_params; with none identified, the
linear reference it judged the effects against). Both stream unfiltered (simulator filter_cfc
0): the objective filters the model like the data channel, so they are the responses the
diagnosis scored and `mkm compare` on the recording shows before and after on the same
footing. The simulator is
then left with the fitted k and c and no effects. RESULT carries the diagnosis JSON (`mkm
diagnose --json`) under 'diagnosis', with a 'ros' section naming the runs and their errors.
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np
from rclpy.parameter import Parameter

from mkm_ros import diagnosis as fx
from mkm_ros.diagnosis import run_diagnosis
from mkm_ros.fitting.fit import evaluate
from mkm_ros.nodes.remotes import FitFailed, check_same, doubles
from mkm_ros.reporting.diagnosis import summary_lines, write_report

SAME_RUN_REL = 1e-6  # a streamed diagnosis run whose error differs more is warned about
T = Parameter.Type


def diagnose(node, result):
    """Diagnose the fit in-process, stream its before/after runs; (result, its JSON)."""
    p, log = node.problem, node.get_logger()
    # the core's response of the fitted parameters (the graph's reply has no mass states)
    baseline = replace(result, response=p.simulate(p.vector(result.parameters)[None, :]))
    stages = []

    def progress(stage, it, total):
        if stage not in stages:
            stages.append(stage)
            log.info(f'diagnosis: {stage} ({total} iterations)')

    log.info(f'diagnosing the fit residual ({p.pso.particles} particles x {p.pso.iterations} '
             f'iterations per fit, {node.diagnosis_substeps} substeps)')
    diag = run_diagnosis(p, baseline=baseline, substeps=node.diagnosis_substeps,
                         progress=progress)
    for line in summary_lines(diag):
        log.info(line)
    if node.diagnosis_report:
        for f in write_report(diag, node.diagnosis_report):
            log.info(f'wrote {f}')
    cfc = 0  # the objective filters the model like the data: the runs stream unfiltered
    r = node.first_live('diagnosis runs')
    n_base = 2 * p.chain.n_elements
    ext_x = diag.extended_x
    runs = {'baseline': _run(node, r, 'baseline', diag.baseline_x, (), [], cfc),
            'extended': _run(node, r, 'extended', ext_x[:n_base],
                             tuple(e.name for e in diag.effects), ext_x[n_base:], cfc)}
    body = diag.to_json()
    want, got = body['extended']['error'], runs['extended']['error']
    if abs(got - want) > SAME_RUN_REL * abs(want):
        log.warning(f"the streamed extended run's error {got:.6g} m/s² differs from the "
                    f"diagnosis' {want:.6g} m/s²")
    # leave the simulator as after the fit: fitted k and c, the plain chain
    try:
        node.set_parameters(r, doubles(result.parameters) + [
            Parameter('effects', T.STRING_ARRAY, []),
            Parameter('effect_params', T.DOUBLE_ARRAY, []),
            Parameter('filter_cfc', T.INTEGER, 0), Parameter('run_kind', T.STRING, 'final')],
            'the fitted linear chain')
    except FitFailed as exc:
        log.warning(f'{exc}; it keeps the extended model')
    body['ros'] = {'simulator': r.name, 'filter_cfc': cfc, 'substeps': node.diagnosis_substeps,
                   'runs': runs, 'errors_note': _errors_note(cfc, runs['baseline']['error'])}
    return diag, body


def _errors_note(cfc: int, streamed: float) -> str:
    filtered = f'CFC {cfc} filtered' if cfc else 'unfiltered'
    return ((f"baseline.error is the fit's (as `mkm fit`: unfiltered model); the streamed "
             f'baseline run (same k and c, {filtered}) has runs.baseline.error = '
             f'{streamed:.6g} m/s². ' if cfc else
             "all model responses are unfiltered: runs.baseline.error is baseline.error "
             "(the fit's). ") +
            f'linear_reference.error, extended.error and runs.*.error are {filtered} model '
            'responses against the data; runs.baseline -> runs.extended is the before/after '
            'that `mkm compare` reads from the recording, while the diagnosis judges the '
            'effects against linear_reference (the linear chain refitted with the '
            "candidates' budget)")


def _core_response(node, kc, effects: tuple, effect_params, cfc: int):
    """Return the core's response of a diagnosis run, as the simulator computes it."""
    p = node.problem
    if not effects and not cfc:
        return p.simulate(np.asarray(kc, float))
    model = fx.ExtendedModel(p, tuple(fx.get(e) for e in effects), node.diagnosis_substeps,
                             cfc or None)
    return model.simulate(np.concatenate([np.asarray(kc, float),
                                          np.asarray(effect_params, float)]))


def _run(node, r, kind: str, kc: np.ndarray, effects: tuple, effect_params, cfc: int) -> dict:
    """Set k, c, effects and filter on r, evaluate (for the error), stream a run of kind."""
    p = node.problem
    values = p.parameters(kc)
    extra = [Parameter('effects', T.STRING_ARRAY, list(effects)),
             Parameter('effect_params', T.DOUBLE_ARRAY, [float(v) for v in effect_params]),
             Parameter('filter_cfc', T.INTEGER, int(cfc)),
             Parameter('diagnosis_substeps', T.INTEGER, int(node.diagnosis_substeps)),
             Parameter('run_kind', T.STRING, kind),
             Parameter('real_time_factor', T.DOUBLE, float(node.final_rtf))]
    response = node.set_and_evaluate(r, doubles(values) + extra, f'the {kind} run')
    names = [f'{e}.{n}' for e in effects for n in fx.get(e).param_names]
    if response.parameters != dict(values, **dict(zip(names, map(float, effect_params)))):
        raise FitFailed(f"simulator '{r.name}' evaluated other parameters than the {kind} "
                        'run (changed by another client?)')
    core = _core_response(node, kc, effects, effect_params, cfc)
    check_same(r, response, core, f'the {kind} run', node.get_logger())
    metrics = evaluate(p, core)
    run_id = node.stream_run(r, response.t_s, kind)
    return {'run_id': run_id, 'effects': list(effects),
            'effect_params': [float(v) for v in effect_params], 'filter_cfc': int(cfc),
            'parameters': response.parameters, 'error': metrics['error'], 'metrics': metrics}
