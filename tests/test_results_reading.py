"""RESULTS.md's reading on a small fake run: the paper's claims first (which hold, which do
not), then one sentence per table in table order, ties collapsed."""

from __future__ import annotations

from hierzoo.evaluation.reading import reading, table_order
from hierzoo.evaluation.report import summarize


def _records(n: int, survived: bool, steps: int = 200, max_rho: float = 0.9,
             vetoes: int = 0, wall_s: float = 0.2) -> list[dict]:
    return [{"episode": i, "survived": survived, "failure_mode": "time_limit" if survived
             else "game_over", "steps": 200 if survived else steps + i, "simulations": 2,
             "wall_s": wall_s, "max_rho": max_rho + 0.01 * i, "vetoes": vetoes, "reward": 1.0}
            for i in range(n)]


RECORDS = {
    "stress": {
        "flat": _records(8, False, steps=45, max_rho=1.20),
        "flat+simulate": _records(8, False, steps=45, max_rho=1.15, vetoes=20),  # no longer
        "hier+simulate": _records(8, True, max_rho=0.85),
        "donothing+simulate": _records(8, False, steps=90),
        "donothing+projection": _records(8, True, wall_s=2.0),
    },
    "icaps": {"donothing+simulate": _records(8, True),
              "donothing+projection": _records(8, True, wall_s=0.6)},
}
SUMMARIES = {s: {c: summarize(recs) for c, recs in ctrls.items()} for s, ctrls in RECORDS.items()}


def _table(number, scenario, rows, against=""):
    return {"number": number, "scenario": scenario, "columns": ["steps", "max_rho", "vetoes"],
            "against": against, "versus": [],
            "rows": [{"label": c, "controller": c, "paper": list(p)} for c, p in rows]}


TABLES = [  # out of order on purpose: the reading sorts by table number
    _table("IX", "icaps", [("donothing+simulate", ()), ("donothing+projection", ())],
           against="simulate"),
    _table("II", "stress", [("flat", (50.35, 1.21, 0.0)), ("flat+simulate", (158.0, 1.14, 23.6)),
                            ("hier+simulate", (200.0, 0.85, 0.25))]),
    _table("VIII", "stress", [("donothing+simulate", ()), ("donothing+projection", ())],
           against="simulate"),
]


def test_the_reading_states_the_claims_first_then_one_sentence_per_table_in_order():
    text = reading(SUMMARIES, TABLES, RECORDS)
    claims, tables = text.split("**Table by table.**")
    assert claims.startswith("**The paper's claims.** 3 of the 4 checked here hold")
    verdicts = [line.split(". ")[0] for line in claims.splitlines() if line.startswith("- ")]
    assert verdicts == ["- Holds"] * 3 + ["- Does not hold"]  # the ones that hold first
    assert "- Does not hold. Table II: the shield lengthens flat RL's episodes" in claims
    assert "- Holds. Table II: hierarchical + shield survives every stress episode" in claims
    assert "- Holds. Table II: flat RL fails early under stress (paper 50.35 steps)" in claims
    sentences = [line for line in tables.splitlines() if line.startswith("- ")]
    assert [s.split(" (")[0] for s in sentences] == ["- Table II", "- Table VIII", "- Table IX"]
    assert all(s.count(". ") == 0 for s in sentences)  # one sentence each


def test_ties_are_collapsed_and_differences_named():
    text = reading(SUMMARIES, TABLES, RECORDS)
    assert "- Table IX (icaps): no shield differs from `simulate` on icaps in a single episode" in text
    assert "against `simulate` on the same episodes, `donothing+projection` +100 ± 0 points" in text
    assert "takes 10 ms a step against `donothing+simulate`'s 2" in text  # wall: not in tables
    assert "4 of the paper's 9 numbers" in text  # flat's steps, max ρ, vetoes; hier's steps
    assert "+0 −0" not in text and "+0 ± 0 points" not in text


def test_table_numbers_sort_as_numbers():
    assert sorted(["X", "XVI", "IX", "IV", "XI", "I"], key=table_order) == [
        "I", "IV", "IX", "X", "XI", "XVI"]
