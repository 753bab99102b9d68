#!/bin/bash
# guided_keys_sweep.sh: hier.pt's guided-search keys on stress_val, one factor at a time (session 37)
cd "$(dirname "$0")/../../.." && mkdir -p runs/s37
PY=${PYTHON:-.venv/bin/python}  # the README's venv, or PYTHON=...
run() { name=$1; patch=$2
  [ -f runs/s37/$name.json ] && return
  $PY docs/foresight/probes/with_search_keys.py checkpoints/hier.pt runs/s37/$name.pt "$patch" >/dev/null
  $PY eval/evaluate.py --controller hier+safer --checkpoint runs/s37/$name.pt --scenario stress_val --workers 2 --out runs/s37/$name.json --quiet
  echo "$(date +%T) $name $patch"
}
run base '{}'
run topk4 '{"top_k": 4}'
run topk6 '{"top_k": 6}'
run topk8 '{"top_k": 8}'
run nostop '{"stop_below": null}'
run stop095 '{"stop_below": 0.95}'
run danger092 '{"rho_danger": 0.92}'
run danger090 '{"rho_danger": 0.9}'
run danger097 '{"rho_danger": 0.97}'
run nowatch '{"watch_above": null}'
run watch085 '{"watch_above": 0.85}'
run nopen '{"penalties": {}}'
run pen010 '{"penalties": {"disconnect_line": 0.1, "redispatch": 0.1}}'
run gain0 '{"min_gain": 0.0}'
run gain003 '{"min_gain": 0.03}'
run noreconn '{"reconnect_below": null}'
run reconn095 '{"reconnect_below": 0.95}'
run noopt '{"optimised": false}'
