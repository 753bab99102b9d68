# keys_run.sh, sourced by the session-37 probe scripts: run NAME SCENARIO PATCH plays a copy
# of hier.pt with its search keys changed by the JSON PATCH (with_search_keys.py) on SCENARIO
# into runs/s37/NAME_SCENARIO.json, unless that file exists (a rerun resumes).
cd "$(dirname "${BASH_SOURCE[0]}")/../../.." && mkdir -p runs/s37
PY=${PYTHON:-.venv/bin/python}  # the README's venv, or PYTHON=...
run() { name=$1; scen=$2; patch=$3
  [ -f runs/s37/${name}_$scen.json ] && return
  $PY docs/foresight/probes/with_search_keys.py checkpoints/hier.pt runs/s37/$name.pt "$patch" >/dev/null
  $PY eval/evaluate.py --controller hier+safer --checkpoint runs/s37/$name.pt --scenario "$scen" \
    --workers 2 --out runs/s37/${name}_$scen.json --quiet
  echo "$(date +%T) $name $scen $patch"
}
