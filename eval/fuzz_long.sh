#!/usr/bin/env bash
# The long fuzz run behind docs/RELIABILITY.md: each test with its own example count
# (statistics to $STATS, default runs/fuzz_stats.json; run from anywhere: bash eval/fuzz_long.sh).
set -u
cd "$(dirname "$0")/.."
export PYTHONPATH=$PWD HIERZOO_FUZZ_PROFILE=long HIERZOO_FUZZ_STATS=${STATS:-runs/fuzz_stats.json}
PY=${PYTHON:-python}
for spec in "test_fuzz_options.py::test_fuzz_reset_options 6000" \
            "test_fuzz_actions.py::test_fuzz_action_sequences 3500" \
            "test_fuzz_options.py::test_fuzz_env_options 600"; do
  set -- $spec
  start=$(date +%s)
  HIERZOO_FUZZ_EXAMPLES=$2 $PY -m pytest -q "tests/$1" --hypothesis-show-statistics -p no:randomly
  echo "== $1 $2 examples: exit $? in $(( $(date +%s) - start )) s"
done
