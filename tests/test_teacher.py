"""The search teacher and the imitation script: bounded, quiet out of danger, loadable output."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from conftest import load_script

import hierzoo
from hierzoo.actions.intents import INTENTS
from hierzoo.controllers import resolve_controller
from hierzoo.evaluation.scenarios import get_scenario
from hierzoo.planners.guided import GuidedPlanner
from hierzoo.planners.policy import CheckpointError, load_checkpoint


def _load(name: str) -> object:
    return load_script(f"train/{name}.py")


def test_teacher_plays_intents_quietly_out_of_danger_and_acts_in_danger():
    spec = resolve_controller("teacher")
    assert spec.mode == "hierarchical"
    teacher = spec.make_planner()
    quiet = acted = 0
    for name, index in (("nominal", 0), ("stress", 4)):  # stress 4: 0000@240/L1, rho 1.26
        scen = get_scenario(name)
        env = hierzoo.raw_env(**scen.env_kwargs() | {"max_steps": 20}, **spec.env_kwargs())
        env.reset(seed=0, options=scen.reset_options(scen.episodes[index], 20))
        while not (env.terminations["shield_0"] or env.truncations["shield_0"]):
            obs, ob = env.grid_observation, env.observe("planner_0")
            before = teacher.simulations
            action = teacher.act(ob, env.planner_context("planner_0"))
            assert ob["action_mask"][action]
            reconnectable = np.any(~obs.line_status & (obs.time_before_cooldown_line == 0))
            split = ob["action_mask"][INTENTS.index("revert_topology")]
            if obs.rho.max() <= teacher.rho_danger and not reconnectable and not split:
                assert (teacher.simulations - before, action) == (0, 0)
                quiet += 1
            elif obs.rho.max() > teacher.rho_danger:
                assert teacher.simulations > before
                acted += action != 0
            env.step(action)
            env.step(int(env.observe("shield_0")["action_mask"].argmax()))
        env.close()
    assert quiet > 0 and acted > 0


def test_teacher_refuses_the_flat_layout():
    env = hierzoo.raw_env(mode="flat", max_steps=5)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="hierarchical"):
        resolve_controller("teacher").make_planner().act(env.observe("planner_0"), env.planner_context("planner_0"))
    env.close()


def test_imitation_writes_a_policy_that_evaluates_and_fine_tunes(tmp_path):
    imitate, ppo = _load("imitate"), _load("ppo")
    out = tmp_path / "bc"
    assert imitate.main(["--out", str(out), "--workers", "1", "--teacher-episodes", "1",
                         "--dagger-rounds", "1", "--dagger-episodes", "1", "--epochs", "1",
                         "--max-steps", "12", "--search", '{"top_k": 2}',
                         "--act-above", "0.95"]) == 0
    data = load_checkpoint(out / "checkpoint.pt")
    assert data["mode"] == "hierarchical" and data["round"] == 1
    assert (out / "progress.csv").read_text().count("\n") == 3  # header and two rounds
    assert data["search"] == {"top_k": 2}  # deployed as a bounded search
    assert isinstance(resolve_controller("hier+shield", out / "checkpoint.pt").make_planner(),
                      GuidedPlanner)

    ft = tmp_path / "ft"
    assert ppo.main(["--init-from", str(out), "--out", str(ft), "--num-envs", "1",
                     "--num-steps", "8", "--num-minibatches", "1", "--total-steps", "8",
                     "--update-epochs", "1", "--learning-rate", "0", "--no-progress"]) == 0
    for k, v in load_checkpoint(ft / "checkpoint.pt")["model"].items():
        assert torch.allclose(v, data["model"][k]), k  # lr 0: the imitated weights, unchanged
    assert load_checkpoint(ft / "checkpoint.pt")["search"] == {"top_k": 2}  # and their search
    assert load_checkpoint(ft / "checkpoint.pt")["act_above"] == 0.95  # every deployment key
    with pytest.raises(CheckpointError, match="hidden"):
        ppo.train(ppo.Args(init_from=str(out), hidden=32, out=str(tmp_path / "bad"),
                           num_envs=1, num_steps=8, num_minibatches=1, total_steps=8,
                           progress=False))


def test_a_second_grounding_of_the_same_step_is_free_and_the_same():
    scen = get_scenario("stress")
    env = hierzoo.raw_env(**scen.env_kwargs() | {"max_steps": 5}, mode="hierarchical")
    env.reset(seed=0, options=scen.reset_options(scen.episodes[4], 5))
    obs = env.grid_observation
    first = env.grounder.ground(obs, "topology")
    again = env.grounder.ground(obs, "topology")
    assert first.simulations > 0 and again.simulations == 0
    assert again.action == first.action and again.prediction == first.prediction
    env.close()


def test_imitation_resumes_to_the_same_weights(tmp_path, capsys):
    imitate = _load("imitate")
    tiny = ["--workers", "1", "--teacher-episodes", "1", "--dagger-rounds", "1",
            "--dagger-episodes", "1", "--epochs", "2", "--max-steps", "10"]
    full, cut = tmp_path / "full", tmp_path / "cut"
    assert imitate.main([*tiny, "--out", str(full)]) == 0
    assert imitate.main([*tiny, "--out", str(cut), "--stop-after", "0"]) == 0
    assert load_checkpoint(cut / "checkpoint.pt")["round"] == 0
    assert imitate.main(["--resume", str(cut)]) == 0
    a, b = load_checkpoint(full / "checkpoint.pt"), load_checkpoint(cut / "checkpoint.pt")
    assert b["round"] == 1
    for k, v in a["model"].items():
        assert torch.equal(v, b["model"][k]), k

    # killed inside round 0, after its first episode was saved: no checkpoint yet, the
    # round's saved episode is read back, the other played, and the weights are the same
    early = tmp_path / "early"
    two = [*tiny[:2], "--teacher-episodes", "2", *tiny[4:]]
    whole = tmp_path / "whole"
    assert imitate.main([*two, "--out", str(whole), "--stop-after", "0"]) == 0
    assert imitate.main([*two, "--out", str(early), "--stop-after", "0"]) == 0
    for name in ("checkpoint.pt", "round0/episode1.npz"):
        (early / name).unlink()
    assert imitate.main(["--resume", str(early), "--stop-after", "0"]) == 0
    a, b = load_checkpoint(whole / "checkpoint.pt"), load_checkpoint(early / "checkpoint.pt")
    assert all(torch.equal(v, b["model"][k]) for k, v in a["model"].items())
    (early / "checkpoint.pt").unlink()
    (early / "round0" / "episode0.npz").write_bytes(b"not an archive")  # a torn disk
    assert imitate.main(["--resume", str(early)]) == 2
    assert "episode0.npz is no saved imitation episode" in capsys.readouterr().err


def test_imitation_with_act_above_labels_acting_intents_in_danger(tmp_path):
    from hierzoo.planners.teacher import teacher_target

    imitate = _load("imitate")

    class Scored:  # a teacher whose best choice in danger is do nothing, then topology
        simulations = 0

        def intent_scores(self, context, mask):
            return {0: 1.0, 3: 1.2, 1: 1.5}

    class Env:
        def planner_context(self, agent):
            return None

    mask = np.array([1, 1, 0, 1, 0, 0], bool)
    acting = mask.copy()
    acting[0] = False
    label, target, own = teacher_target(Scored(), Env(), mask, 0.0, acting)
    assert (label, own) == (3, 0) and target.tolist() == [0, 0, 0, 1, 0, 0]
    assert teacher_target(Scored(), Env(), mask, 0.0)[:1] == (0,)  # rule off
    only = np.zeros(6, bool)
    only[5] = True  # nothing the teacher scored is allowed: no loss on this state
    label, target, own = teacher_target(Scored(), Env(), mask, 0.0, only)
    assert (label, own) == (0, 0) and not target.any()

    out = tmp_path / "act"
    assert imitate.main(["--out", str(out), "--workers", "1", "--teacher-episodes", "1",
                         "--dagger-rounds", "0", "--epochs", "1", "--max-steps", "8",
                         "--act-above", "0.95"]) == 0
    data = load_checkpoint(out / "checkpoint.pt")
    assert data["act_above"] == 0.95
    assert resolve_controller("hier+safer", out / "checkpoint.pt").make_planner().act_above == 0.95


def test_the_teacher_adds_its_penalty_to_disconnections_only():
    from hierzoo.planners.teacher import DISCONNECT, SearchTeacher

    scen = get_scenario("stress")
    env = hierzoo.raw_env(**scen.env_kwargs() | {"max_steps": 5}, mode="hierarchical")
    env.reset(seed=0, options=scen.reset_options(scen.episodes[4], 5))  # rho 1.26
    ctx, mask = env.planner_context("planner_0"), env.observe("planner_0")["action_mask"]
    plain = SearchTeacher(disconnect_penalty=0.0).intent_scores(ctx, mask.astype(bool))
    cautious = resolve_controller("teacher_dp").make_planner()  # the old name, an alias
    scores = cautious.intent_scores(ctx, mask.astype(bool))
    assert DISCONNECT in plain and set(scores) == set(plain)
    for k, v in plain.items():
        assert scores[k] == pytest.approx(v + (0.05 if k == DISCONNECT else 0.0))
    env.close()


def test_imitation_curriculum_keeps_only_the_hard_cases():
    from hierzoo.evaluation.training_episodes import CASE14, training_pool
    from hierzoo.training.imitation import hard_cases

    pool, _ = training_pool(CASE14)
    hard = hard_cases(pool, 1.0)
    assert 0 < len(hard) < len(pool) and all(c["initial_max_rho"] >= 1.0 for c in hard)
    assert hard_cases(pool, 0.0) is pool
    with pytest.raises(ValueError, match="no training case"):
        hard_cases(pool, 99.0)


@pytest.mark.slow
def test_imitation_replays_a_hung_episode_to_the_same_weights(tmp_path, monkeypatch, capsys):
    """Episode 1's worker hangs on its first attempt: the pool kills it at the deadline, plays
    the episode again, and the run ends on the weights of one played in this process."""
    from hierzoo.workers import HANG_ENV

    imitate = _load("imitate")
    tiny = ["--teacher-episodes", "2", "--dagger-rounds", "0", "--epochs", "1",
            "--max-steps", "8"]
    assert imitate.main([*tiny, "--workers", "1", "--out", str(tmp_path / "plain")]) == 0
    monkeypatch.setenv(HANG_ENV, "1")
    assert imitate.main([*tiny, "--workers", "2", "--task-timeout", "12",
                         "--out", str(tmp_path / "hung")]) == 0
    assert "missed its deadline" in capsys.readouterr().err
    a = load_checkpoint(tmp_path / "plain" / "checkpoint.pt")
    b = load_checkpoint(tmp_path / "hung" / "checkpoint.pt")
    assert all(torch.equal(v, b["model"][k]) for k, v in a["model"].items())


def test_imitation_refuses_a_negative_task_timeout(capsys):
    with pytest.raises(SystemExit) as exc:
        _load("imitate").parse_args(["--task-timeout", "-1"])
    assert exc.value.code == 2
    assert "--task-timeout must be >= 0 seconds" in capsys.readouterr().err


def test_imitation_resumes_no_other_file_and_says_so_in_one_line(tmp_path, capsys):
    """A corrupt checkpoint and one of train/ppo.py were tracebacks (a TypeError for ppo's
    arguments)."""
    from hierzoo.planners.policy import RowPolicy, save_checkpoint

    imitate = _load("imitate")
    corrupt, ppo, edited = tmp_path / "corrupt", tmp_path / "ppo", tmp_path / "edited"
    corrupt.mkdir()
    (corrupt / "checkpoint.pt").write_bytes(b"not a torch file")
    net = RowPolicy(hidden=8)
    policy = {"model": net.state_dict(), "config": net.config(), "mode": "hierarchical"}
    save_checkpoint(ppo / "checkpoint.pt", policy | {"args": {"num_envs": 2}, "update": 3,
                                                     "optimizer": {}})
    save_checkpoint(edited / "checkpoint.pt", policy | {"args": {"num_envs": 2}, "round": 0,
                                                        "optimizer": {}})
    for run, problem in ((corrupt, "is corrupt or not a torch file"),
                         (ppo, "is not a checkpoint of imitate.py"),
                         (edited, "does not take (num_envs): resume it with the script")):
        capsys.readouterr()
        assert imitate.main(["--resume", str(run)]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and problem in err[0]
