"""hierzoo's evaluation scripts (evaluate, paper, report, bench, find_stress_cases, forecasts,
soak, reliability_doc, foresight_probe, foresight_table, compare_runs).

They import the installed package (:mod:`hierzoo.evaluation` holds the scenarios, episode
loops, reports), never each other; this file only lets the tests import them as
``eval.evaluate`` etc.
"""
