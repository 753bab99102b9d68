"""What a run of concrete-move labels holds: is the teacher's choice the one-step rule's?

    python eval/move_labels.py runs/moves

Reads ``train/label_moves.py``'s episode files (plain arrays) and prints, over the states the
replanning teacher rolled moves out at (searched, branch points of its searches, and the
labelled states in danger where it did not search): how many moves it rolled out, how often a move's future
survives, how often the move a one-step rule would pick (the lowest max ρ a step on, among
those rolled out) survives, and which kinds of move survive (split, redispatch, their join,
line switch, do nothing). The student of concrete moves needs to beat the one-step rule
where the two differ: that share is its room.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import Counter
from pathlib import Path

import numpy as np

from hierzoo.agents.foresight_moves import episode_files, states_with_moves


def kind(move: str) -> str:
    """A move's kind from its JSON (grid2op's serialisable dict)."""
    keys = set(json.loads(move))
    parts = [name for name, key in (("split", "set_bus"), ("redispatch", "redispatch"))
             if key in keys]
    if keys & {"set_line_status", "change_line_status"}:
        parts.append("line")
    return "+".join(parts) or "do nothing"


def summarise(run: Path) -> dict[str, object]:
    """The counts :func:`main` prints, over every episode file of ``run``."""
    files = episode_files(run)
    states = labelled = rolled = surviving = any_survives = greedy_survives = differ = 0
    kinds_all, kinds_surviving = Counter(), Counter()
    for path in files:
        with np.load(path, allow_pickle=False) as d:
            with_moves = states_with_moves(d)
            labelled += int((~d["searched"][with_moves]).sum())
            for state in with_moves:
                mine = d["cand_state"] == state
                survived, first = d["cand_survived"][mine], d["cand_first_rho"][mine]
                moves = [str(m) for m in d["cand_move"][mine]]
                states += 1
                rolled += int(mine.sum())
                surviving += int(survived.sum())
                kinds_all.update(kind(m) for m in moves)
                kinds_surviving.update(kind(m) for m, s in zip(moves, survived, strict=True) if s)
                if survived.any():
                    any_survives += 1
                    best = int(np.argmin(first))
                    greedy_survives += bool(survived[best])
                    differ += not survived[best]
    return {"episodes": len(files), "searched_states": states - labelled,
            "labelled_states": labelled, "rolled_out": rolled,
            "surviving": surviving, "states_with_a_survivor": any_survives,
            "one_step_best_survives": greedy_survives, "one_step_best_dies": differ,
            "kinds": {k: [kinds_all[k], kinds_surviving[k]] for k in kinds_all}}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("run", type=Path, help="a train/label_moves.py --out directory")
    args = p.parse_args(argv)
    try:
        s = summarise(args.run)
    except (FileNotFoundError, KeyError, ValueError) as exc:
        print(f"move_labels.py: error: {exc}", file=sys.stderr)
        return 2
    n = max(int(s["states_with_a_survivor"]), 1)
    print(f"{s['episodes']} episodes, {s['searched_states']} searched states, "
          f"{s['labelled_states']} labelled in danger where it did not search, "
          f"{s['rolled_out']} moves rolled out ({s['surviving']} survive the horizon)")
    print(f"states where some move survives: {s['states_with_a_survivor']}; there the "
          f"one-step best survives in {s['one_step_best_survives']} "
          f"({100 * int(s['one_step_best_survives']) / n:.0f}%) and dies in "
          f"{s['one_step_best_dies']} ({100 * int(s['one_step_best_dies']) / n:.0f}%)")
    print("| kind | rolled out | survive |\n|---|---|---|")
    for k, (rolled, alive) in sorted(s["kinds"].items(), key=lambda kv: -kv[1][0]):
        print(f"| {k} | {rolled} | {alive} ({100 * alive / max(rolled, 1):.0f}%) |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
