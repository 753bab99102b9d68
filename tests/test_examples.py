"""Every script in examples/ runs (a few steps each) and prints what it says it does."""

from __future__ import annotations

import subprocess
import sys

import pytest
from conftest import REPO

EXAMPLES = {  # script: (arguments, a piece of what it must print)
    "aec_loop.py": (["--steps", "5"], "episode over after 5 steps"),
    "custom_shield.py": ([], "steps with"),
    "grid2op_runner.py": (["--steps", "8"], "8/8 steps"),
    "your_grid2op_agent.py": (["--episodes", "1"], "your agent + safer"),
    "zonal_idf.py": (["--steps", "3"], "3 planners; substations per zone"),
    "parallel_loop.py": (["--steps", "5"], "5 steps"),
}


def test_every_example_is_listed_here():
    assert sorted(p.name for p in (REPO / "examples").glob("*.py")) == sorted(EXAMPLES)


@pytest.mark.parametrize("script", sorted(EXAMPLES))
def test_example_runs(script):
    args, expected = EXAMPLES[script]
    out = subprocess.run([sys.executable, str(REPO / "examples" / script), *args],
                         capture_output=True, text=True, timeout=600, cwd=REPO)
    assert out.returncode == 0, out.stderr[-2000:]
    assert expected in out.stdout, out.stdout[-2000:]
