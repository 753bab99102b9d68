#!/bin/bash
# forecast_until.sh: hier.pt + the forecast search of hier_forecast.pt in each episode's first
# N steps only, on stress_wide and stress_val (session 37). It needs forecast_until.patch
# applied (git apply docs/foresight/probes/forecast_until.patch); the patch is not on main.
source "$(dirname "$0")/keys_run.sh"
for n in 3 6; do
  for s in stress_wide stress_val; do
    run until$n $s "{\"forecast_search\": {\"look_above\": 0.9}, \"forecast_default\": \"expert\", \"forecast_until\": $n}"
  done
done
