"""A copy of a checkpoint with keys of its ``search`` changed, as the session-37 sweeps made
them:

    python docs/foresight/probes/with_search_keys.py checkpoints/hier.pt out.pt '{"top_k": 4}'

A key set to null is removed (the planner's default then applies)."""
import json
import sys

from hierzoo.agents.policy import load_checkpoint, save_checkpoint

base, out, patch = sys.argv[1], sys.argv[2], json.loads(sys.argv[3])
data = load_checkpoint(base)
search = dict(data.get("search", {}))
for key, value in patch.items():
    if value is None:
        search.pop(key, None)
    else:
        search[key] = value
data["search"] = search
save_checkpoint(out, data)
print(out, search)
