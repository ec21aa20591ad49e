"""Diagnosis: from a fit residual to the physical effect the linear chain lacks.

The facade the fronts use (cli/diagnose.py, nodes/optimizer.py, nodes/simulator.py):
``run_diagnosis`` (diagnosis.flow), ``library()`` and ``get(name)`` (the effect catalogue,
diagnosis.effects), ``ExtendedModel`` (the chain plus effects bound to a fitting problem,
diagnosis.model), ``DEFAULT_SUBSTEPS`` and ``data_cfc``.
"""
from mkm_ros.diagnosis.effects import get, library
from mkm_ros.diagnosis.flow import run_diagnosis
from mkm_ros.diagnosis.model import DEFAULT_SUBSTEPS, ExtendedModel, check_substeps, data_cfc
from mkm_ros.diagnosis.result import DiagnosisResult

__all__ = ['run_diagnosis', 'library', 'get', 'ExtendedModel', 'DEFAULT_SUBSTEPS', 'data_cfc',
           'DiagnosisResult', 'check_substeps']
