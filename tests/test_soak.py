"""The soak's short form: a few hundred AEC steps and a small pool run stay flat."""

from __future__ import annotations

from conftest import load_script

soak = load_script("eval/soak.py")

#: Bound of the short form (the full soak allows 50 MB over 20,000 AEC steps).
MAX_GROWTH_MB = 20.0


def test_env_soak_short_form_is_flat():
    part = soak.soak_env(aec_steps=400, resets=40)
    assert part["aec_steps"] >= 400 and part["resets"] >= 40
    results = {"env": part}
    assert soak.verdict(results, MAX_GROWTH_MB) == [], soak.growth(part)
    assert part["warm"]["fds"] > 0 and part["end"]["threads"] >= 1  # measured, not zeros


def test_pool_soak_short_form_is_flat():
    part = soak.soak_pool(episodes=20, max_steps=5, workers=2, chunk=5)
    assert part["episodes"] == 20 and not part["workers_respawned"]
    assert set(part["warm"]) == {"parent", "worker_0", "worker_1"}
    assert soak.verdict({"pool": part}, MAX_GROWTH_MB) == [], soak.growth(part)
