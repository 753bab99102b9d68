"""hierzoo's evaluation: scenarios (and the train/eval split), the scripted loops, reports.

Importable as ``hierzoo.evaluation.scenarios`` etc. from the repository root; the scripts put the root on
``sys.path`` themselves so that ``python eval/evaluate.py`` works from anywhere.
"""
