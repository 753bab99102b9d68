"""hierzoo's evaluation scripts (evaluate, paper, report, compare_runs, bench, soak,
reliability_doc, find_stress_cases, forecasts).

They import the installed package (:mod:`hierzoo.evaluation` holds the scenarios, episode
loops, reports), never each other; this file only lets the tests import them as
``eval.evaluate`` etc.
"""
