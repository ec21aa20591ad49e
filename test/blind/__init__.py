"""Blind crash pulses for judging ``mkm diagnose``, written apart from mkm_ros.

truth.py integrates its own lumped-mass vehicle (scipy solve_ivp, its own element laws),
acquire.py turns a truth into what a lab delivers (sampling, anti-alias, noise, ADC steps,
a zero-phase channel filter, pre-trigger) and writes the ACD CSV, cases.py lists the cases
with the verdict each must get. Nothing here imports mkm_ros or copies its formulas,
masses, filters or constants.
"""
