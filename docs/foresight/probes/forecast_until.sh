#!/bin/bash
# forecast_until.sh: hier.pt + the forecast search of hier_forecast.pt in each episode's first
# N steps only, on stress_wide and stress_val (session 37). It needs forecast_until.patch
# applied (git apply docs/foresight/probes/forecast_until.patch); the patch is not on main.
cd "$(dirname "$0")/../../.." && mkdir -p runs/s37
PY=${PYTHON:-.venv/bin/python}  # the README's venv, or PYTHON=...
run() { name=$1; scen=$2; patch=$3
  [ -f runs/s37/${name}_$scen.json ] && return
  $PY docs/foresight/probes/with_search_keys.py checkpoints/hier.pt runs/s37/$name.pt "$patch" >/dev/null
  $PY eval/evaluate.py --controller hier+safer --checkpoint runs/s37/$name.pt --scenario $scen --workers 2 --out runs/s37/${name}_$scen.json --quiet
}
for n in 3 6; do
  for s in stress_wide stress_val; do
    run until$n $s "{\"forecast_search\": {\"look_above\": 0.9}, \"forecast_default\": \"expert\", \"forecast_until\": $n}"
  done
done
