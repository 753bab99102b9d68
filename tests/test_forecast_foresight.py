"""The foresight search on forecasts: what it plays from only the observation and grid2op's
forecasts, with no privilege."""

from __future__ import annotations

import grid2op
import numpy as np
import pytest

import hierzoo
from hierzoo.agents.controllers import CHECKPOINT_DIR, SCRIPTED, resolve_controller
from hierzoo.agents.forecast_foresight import (
    FLOW_PARTS,
    ExactForecastForesight,
    ForecastForesight,
    WatchfulForecastForesight,
    forecast_env,
    held_forecast,
)
from hierzoo.agents.policy import load_checkpoint, save_checkpoint
from hierzoo.agents.privileged import FuturePort, bind_privileged, is_privileged
from hierzoo.evaluation.episodes import run_episode
from hierzoo.evaluation.scenarios import episode_seed, get_scenario
from hierzoo.predict import grid2op_private
from hierzoo.predict.simulation import predict
from tests.conftest import without_wall

WIDE = get_scenario("stress_wide")
#: stress_wide episode 22, 0000@276/L15: do nothing loses it at step 3.
DOOMED = 22


def _env(steps: int, index: int, mode: str = "hierarchical") -> hierzoo.raw_env:
    env = hierzoo.raw_env(**WIDE.env_kwargs() | {"max_steps": steps}, mode=mode, shield="none")
    grid2op_private.canonical_opponent(env.grid_env, 0, steps)
    env.reset(seed=0, options=WIDE.reset_options(WIDE.episodes[index], steps))
    return env


def _shipped_with(path, **search):
    """The shipped hier.pt with ``search`` added to its search key (``None`` values
    removed), saved at ``path``."""
    shipped = load_checkpoint(CHECKPOINT_DIR / "hier.pt")
    merged = {k: v for k, v in (shipped["search"] | search).items() if v is not None}
    save_checkpoint(path, shipped | {"search": merged})
    return path


def _play_guided(checkpoint, index: int, steps: int, planner=None, scenario=WIDE,
                 **env_options) -> dict:
    """The record of ``hier+safer`` with ``checkpoint`` on ``scenario``'s episode ``index``
    (stress_wide's by default; ``env_options``: more env constructor options)."""
    spec = resolve_controller("hier+safer", checkpoint)
    env = hierzoo.raw_env(**scenario.env_kwargs() | {"max_steps": steps} | env_options,
                          **spec.env_kwargs())
    record = run_episode(env, planner or spec.make_planner(), scenario, scenario.episodes[index],
                         episode_seed(0, index), "hier+safer", steps)
    env.close()
    return record


def test_a_forecast_env_starts_at_the_observation_and_foresees_the_game_over():
    env = _env(20, DOOMED)
    obs = env.grid_env.current_obs
    future = forecast_env(obs, 12)
    start = future.current_obs
    assert np.allclose(start.rho, obs.rho) and np.array_equal(start.line_status, obs.line_status)
    assert np.array_equal(start.topo_vect, obs.topo_vect)
    real, noop = env.grid_env.copy(), env.grid_env.action_space({})
    ends: dict[str, int] = {}
    for step in range(1, 4):  # doing nothing ends the game within 3 steps, in both
        a, _, done_real, _ = real.step(noop)
        if "future" not in ends:
            b, _, done_future, _ = future.step(future.action_space({}))
            if done_future:
                ends["future"] = step
            elif not done_real:
                assert np.abs(a.rho - b.rho).max() < 0.05  # a forecast: loadings a few % apart
        if done_real:
            ends["real"] = step
            break
    # the forecast env starts its overflow timers from the observation's (1 here, where the
    # real env's own count is a step behind): it foresees the trip no later than it comes
    assert ends["future"] <= ends["real"] <= 3
    for e in (future, real):
        e.close()
    env.close()


def test_the_first_step_ahead_replays_the_observation_or_plays_the_forecast_as_told():
    """``get_forecast_arrays`` starts with the observation's own injections, and
    ``get_env_from_external_forecasts`` prepends them once more: by default (``"now"``, what
    every search measured played) the first step ahead replays them, then the t+1 forecast
    is held; ``"forecast"`` plays the t+1 forecast from the first step."""
    env = _env(20, 3)
    obs = env.grid_env.current_obs
    now_and_next = obs.get_forecast_arrays()[0]
    assert np.allclose(now_and_next[0], obs.load_p)
    assert not np.allclose(now_and_next[1], obs.load_p)
    for first_step, first_loads in (("now", obs.load_p), ("forecast", now_and_next[1])):
        future = forecast_env(obs, 4, held_forecast(obs, first_step))
        loads = [future.step(future.action_space({}))[0].load_p for _ in range(3)]
        assert np.allclose(loads[0], first_loads, atol=1e-4)
        assert np.allclose(loads[1], now_and_next[1], atol=1e-4)  # then the forecast, held
        assert np.allclose(loads[2], now_and_next[1], atol=1e-4)
        future.close()
    assert ForecastForesight().first_step == "now"
    with pytest.raises(ValueError, match="first_step"):
        ForecastForesight(first_step="tomorrow")
    env.close()


def test_a_forecast_env_that_diverges_leaves_the_default_move_not_an_error(monkeypatch):
    """stress_val 34 with ``first_step="forecast"`` once met a forecast env whose first power
    flow diverged, and the exception ended the episode as an error. Now that step plays the
    default move unchecked, counted in ``forecast_failures``. Here every forecast env of the
    look-ahead fails from the first step on; only the one-row env on the observation's own
    injections, which builds the action catalogue then, is made: the planner plays the
    expert's moves and the episode runs on."""
    from hierzoo.agents import forecast_foresight

    def diverging(obs, steps, *args, real=forecast_foresight.forecast_env, **kwargs):
        if steps > 1:
            raise grid2op.Exceptions.Grid2OpException("the powerflow diverge at iteration 0")
        return real(obs, steps, *args, **kwargs)

    monkeypatch.setattr(forecast_foresight, "forecast_env", diverging)
    planner = ForecastForesight()
    env = _env(10, DOOMED)
    record = run_episode(env, planner, WIDE, WIDE.episodes[DOOMED], episode_seed(0, DOOMED),
                         "foresight_forecast", 10)
    env.close()
    assert record["failure_mode"] != "error", record.get("error")
    assert planner.forecast_failures == record["steps"] and planner.searches == 0


def test_a_forecast_nodes_prediction_is_its_next_step():
    """A forecast env's observation forecasts nothing beyond now: ``simulate`` runs on its own
    injections (``time_step=0``), the forecast's next step's too. (Not to the digit: the step
    dispatches the slack from the chronic's productions, simulate from the observed ones.)"""
    env = _env(20, 18)  # 0000@204/L15: do nothing lasts 15 steps
    node = forecast_env(env.grid_env.current_obs, 12)
    step_obs = node.step(node.action_space({}))[0]
    with pytest.raises(grid2op.Exceptions.NoForecastAvailable):  # nothing forecast
        step_obs.simulate(node.action_space({}))
    pred = predict(step_obs, node.action_space({}))
    after = node.step(node.action_space({}))[0]
    assert pred.ok and abs(pred.max_rho - float(after.rho.max())) < 0.02
    node.close()
    env.close()


def test_it_is_no_teacher_and_plays_the_same_record_twice():
    planner = ForecastForesight()
    assert SCRIPTED["foresight_forecast"] is ForecastForesight and not is_privileged(planner)
    env = _env(8, DOOMED)
    bind_privileged(planner, env)  # the episode loop's call: it would raise if given the env
    records = []
    for _ in range(2):
        rec = run_episode(env, ForecastForesight(), WIDE, WIDE.episodes[DOOMED],
                          episode_seed(0, DOOMED), "foresight_forecast", 8)
        records.append(without_wall(rec))
    env.close()
    assert records[0] == records[1]
    assert records[0]["steps"] >= 3 and records[0]["simulations"] > 0


def test_an_exact_forecast_replays_the_real_future_and_only_a_teacher_gets_it():
    env = _env(30, 18)
    real = env.grid_env
    for _ in range(3):
        real.step(real.action_space({}))
    future = forecast_env(real.current_obs, 12, FuturePort(env).injections(12))
    copy = real.copy()
    for _ in range(6):  # the chronic's own rows: the loadings the real env reaches
        a = copy.step(copy.action_space({}))[0]
        b = future.step(future.action_space({}))[0]
        assert np.allclose(a.rho, b.rho, atol=1e-6)  # to float32 rounding
    assert is_privileged(ExactForecastForesight) and not is_privileged(ForecastForesight)
    for e in (future, copy):
        e.close()
    env.close()


def test_a_partly_exact_forecast_plays_the_next_real_loads_and_the_forecast_production():
    env = _env(8, 3)
    port, seen = FuturePort(env), []

    class Recording(ExactForecastForesight):
        def coming_injections(self, steps):
            rows = super().coming_injections(steps)
            seen.append((rows, port.injections(steps), held_forecast(env.grid_env.current_obs)))
            return rows

    run_episode(env, Recording(exact_rows=1, exact_production=False), WIDE, WIDE.episodes[3],
                episode_seed(0, 3), "x", 8)
    env.close()
    assert seen
    for rows, real, held in seen:
        for part in (0, 1):  # the loads: the next real row alone (forecast_env holds it)
            np.testing.assert_array_equal(rows[part], real[part][:1])
        for part in (2, 3):  # the production: the observation's forecast, not the real row
            np.testing.assert_array_equal(rows[part], held[part])
        assert not np.allclose(real[2][0], held[2][0])
    with pytest.raises(ValueError, match="exact_rows"):
        ExactForecastForesight(exact_rows=0)


def test_while_no_searched_sequence_is_followed_it_plays_the_experts_moves():
    """stress_wide 3 (0000@9/L1+L12), 40 steps: the expert acts once and no plan dies; the
    planner executes the expert's very actions."""
    from hierzoo.agents.expert import ExpertPlanner

    played, flows = [], []
    for planner, mode in ((ForecastForesight(), "hierarchical"),
                          (WatchfulForecastForesight(), "hierarchical"), (ExpertPlanner(), "flat")):
        env = _env(40, 3, mode)
        executable, actions = env.cycle.executable, []

        def recording(*args, executable=executable, actions=actions, **kwargs):
            action = executable(*args, **kwargs)
            actions.append(action.as_serializable_dict())
            return action

        env.cycle.executable = recording
        rec = run_episode(env, planner, WIDE, WIDE.episodes[3], episode_seed(0, 3), "x", 40)
        env.close()
        played.append(actions)
        flows.append(rec["simulations"])
        assert getattr(planner, "searches", 0) == 0
    assert played[0] == played[1] == played[2] and len(played[0]) == 40 and any(played[0])
    assert flows[2] <= flows[1] < flows[0]  # the watchful one looks ahead only near danger


def test_the_guided_planner_follows_a_searched_sequence_with_a_forecast_search_key(tmp_path):
    """stress_wide 40 (0001@96/L17): the shipped guided planner ends it at step 3 by
    overflow; with a ``forecast_search`` key it follows a sequence searched on forecast
    envs and lasts 8 steps. Its flows include the look-ahead's, split by what they paid
    for: the followed search among them, the parts adding up to the look-ahead's total."""
    path = _shipped_with(tmp_path / "lookahead.pt", forecast_search={}, forecast_default=None)
    planner = resolve_controller("hier+safer", path).make_planner()
    consult, followed = planner.forecast_search.consult, []

    def tracing(*args):
        action = consult(*args)
        followed.append(planner.forecast_search.following)
        return action

    planner.forecast_search.consult = tracing
    plain = _shipped_with(tmp_path / "plain.pt", forecast_search=None)
    records = {"plain": _play_guided(plain, 40, 8),
               "lookahead": _play_guided(path, 40, 8, planner)}
    assert records["plain"]["steps"] == 3 and records["plain"]["failure_mode"] == "overload"
    assert records["lookahead"]["steps"] == 8 and records["lookahead"]["survived"]
    assert any(followed) and records["lookahead"]["simulations"] > 10 * records["plain"]["simulations"]
    parts = planner.forecast_search.flows_by_part
    assert set(parts) == set(FLOW_PARTS) and min(parts.values()) >= 0
    assert sum(parts.values()) == planner.forecast_search.simulations
    assert parts["search_followed"] > 0 and parts["default"] == 0  # the policy's moves: its own


def test_zonal_planners_play_a_looking_ahead_checkpoint_without_its_look_ahead(tmp_path):
    """The look-ahead plans for the whole grid: with 2 zonal planners the same file plays
    its one-step search in danger (flows spent), and the look-ahead none."""
    path = _shipped_with(tmp_path / "lookahead.pt", forecast_search={})
    planner = resolve_controller("hier+safer", path).make_planner()
    record = _play_guided(path, 40, 8, planner, planners=2)
    assert record["steps"] >= 3 and record["simulations"] > 0
    assert planner.forecast_search.simulations == 0


def test_a_bad_forecast_search_key_is_one_clear_error(tmp_path):
    from hierzoo.agents.policy import CheckpointError, RowPolicy

    net = RowPolicy()
    path = tmp_path / "bad.pt"
    save_checkpoint(path, {"model": net.state_dict(), "config": net.config(),
                           "mode": "hierarchical", "search": {"forecast_search": {"depth": 3}}})
    with pytest.raises(CheckpointError, match="forecast_search options.*depth") as err:
        resolve_controller("hier+safer", path)
    assert "\n" not in str(err.value)
    # a word where a flag is asked for ('false' would be truthy), in the key or in the search's
    for search in ({"optimised": "false"}, {"forecast_search": {"optimised": "no"}}):
        save_checkpoint(path, {"model": net.state_dict(), "config": net.config(),
                               "mode": "hierarchical", "search": search})
        with pytest.raises(CheckpointError, match="optimised must be True or False"):
            resolve_controller("hier+safer", path)
    with pytest.raises(ValueError, match="exact_loads must be True or False"):
        ExactForecastForesight(exact_loads="false")


def test_skip_below_and_a_spent_budget_look_ahead_only_where_needed():
    """stress_wide 22 (0000@276/L15, do nothing dies at step 3): with ``skip_below`` above
    any prediction the look-ahead runs only where the move's prediction fails (a failed
    simulation counts as unsafe), so it builds far fewer forecast envs and spends fewer
    flows, and it ends where the expert ends. So does a look-ahead whose budget is nothing;
    a negative budget is an error."""
    with pytest.raises(ValueError, match="flows_per_step"):
        ForecastForesight(flows_per_step=-1.0)
    from hierzoo.agents.expert import ExpertPlanner

    records, copies = {}, {}
    for name, planner in (("skip", ForecastForesight(skip_below=10.0)),
                          ("spent", ForecastForesight(flows_per_step=0.0)),
                          ("look", ForecastForesight()), ("expert", ExpertPlanner())):
        env = _env(8, DOOMED, "flat" if name == "expert" else "hierarchical")
        records[name] = run_episode(env, planner, WIDE, WIDE.episodes[DOOMED],
                                    episode_seed(0, DOOMED), name, 8)
        env.close()
        copies[name] = getattr(planner, "copies", 0)
    assert copies["skip"] < copies["look"] / 2
    assert copies["spent"] <= 2  # a budget of nothing: never a plan, the expert alone
    assert records["skip"]["steps"] == records["spent"]["steps"] == records["expert"]["steps"]
    assert records["skip"]["simulations"] < records["look"]["simulations"]


def test_the_expert_default_checks_the_move_that_saves_stress_wide_25(tmp_path):
    """stress_wide 25 (0000@276/L2+L3), 10 steps: when the look-ahead checks the policy's
    move, the policy does nothing at step 2, the held forecast finds no death and the grid
    dies at step 5; checking the expert's move in danger (``forecast_default: expert``) it
    lives through all 10 steps."""
    steps = {default: _play_guided(_shipped_with(tmp_path / f"{default}.pt", forecast_search={},
                                                 forecast_default=default), 25, 10)["steps"]
             for default in ("policy", "expert")}
    assert steps == {"policy": 5, "expert": 10}


def test_when_the_default_moves_plan_dies_a_surviving_fallback_is_followed_with_no_search():
    """stress_wide 22 (do nothing dies at step 3): with do nothing as the default move and
    the expert's move as the fallback, the step the default's plan dies plays the fallback's
    move, followed, with no search; its plan's flows are the ``fallback`` part. With no
    fallback the search runs there instead."""
    for fallback in (True, False):
        env, search = _env(10, DOOMED), ForecastForesight()
        search.reset(0)
        grid, tried = env.grid_env, []

        def expert(obs, tried=tried, search=search):
            tried.append(search.expert_move(obs))
            return tried[-1]

        for _ in range(3):
            noop = grid.action_space({})
            action = search.consult(grid.current_obs, lambda obs, noop=noop: noop,
                                    expert if fallback else None)
            if search.following or search.searches:
                break
            grid.step(action)
        env.close()
        parts = search.flows_by_part
        assert sum(parts.values()) == search.simulations
        if fallback:
            assert search.following and search.searches == 0 and action == tried[-1] != noop
            assert parts["fallback"] > 0 and parts["search_followed"] == 0
        else:
            assert search.searches == 1 and parts["fallback"] == 0


def test_policy_when_doomed_plays_the_planners_move_where_no_plan_survives(tmp_path):
    """stress_val 80 (0001@9/L3+L11) with the lean file's keys: at step 0 no plan survives
    the look-ahead; the expert's move played there dies at step 3, the planner's own move
    (``policy_when_doomed``) keeps the grid up. Flagged doomed at that step only then."""
    lean = load_checkpoint(CHECKPOINT_DIR / "hier_forecast_lean.pt")["search"]
    steps, doomed = {}, {}
    for on in (False, True):
        path = _shipped_with(tmp_path / f"d{on}.pt", **lean, policy_when_doomed=on)
        planner = resolve_controller("hier+safer", path).make_planner()
        flags, act = [], planner.act

        def tracing(observation, context, act=act, flags=flags, planner=planner):
            intent = act(observation, context)
            flags.append(planner.forecast_search.doomed)
            return intent

        planner.act = tracing
        record = _play_guided(path, 80, 6, planner, get_scenario("stress_val"))
        steps[on], doomed[on] = record["steps"], flags
    assert steps == {False: 3, True: 6}
    assert doomed[True][0] and doomed[False][0]


def test_hier_forecast_follows_optims_move_where_the_experts_plan_dies():
    """stress_wide 25 (0000@276/L2+L3), 20 steps, with hier_forecast.pt's keys (the expert's
    move checked in danger, ``optimised``): once, the expert's move's plan dies and optim's
    relieving move's plan survives; that move is played as the redispatch intent, with no
    search that step."""
    from hierzoo.actions.intents import INTENTS

    planner = resolve_controller("hier+safer", CHECKPOINT_DIR / "hier_forecast.pt").make_planner()
    search, act, fallbacks = planner.forecast_search, planner.act, []

    def tracing(observation, context):
        before = (search.flows_by_part["fallback"], search.searches)
        intent = act(observation, context)
        if search.flows_by_part["fallback"] > before[0]:
            fallbacks.append((intent, search.following, search.searches - before[1]))
        return intent

    planner.act = tracing
    record = _play_guided(CHECKPOINT_DIR / "hier_forecast.pt", 25, 20, planner)
    assert record["survived"] and fallbacks
    assert all(f == (INTENTS.index("redispatch"), True, 0) for f in fallbacks)


def test_a_reused_check_plan_is_extended_a_step_not_rebuilt():
    """stress_wide 28 (0000@300/L17), 15 steps of a long overload, the expert's move as the
    default: with ``reuse_within`` a plan playing this step's move next is kept, so far fewer
    forecast envs are built and fewer flows checked; a negative gap is an error."""
    with pytest.raises(ValueError, match="reuse_within"):
        ForecastForesight(reuse_within=-0.1)
    copies, checks = {}, {}
    for name, search in (("rebuilt", ForecastForesight()), ("reused", ForecastForesight(reuse_within=1.0))):
        env = _env(15, 28)
        search.reset(0)
        grid = env.grid_env
        for _ in range(15):
            _, _, done, _ = grid.step(search.consult(grid.current_obs, search.expert_move))
            if done:
                break
        env.close()
        copies[name], checks[name] = search.copies, search.flows_by_part["check"]
    assert copies["reused"] < copies["rebuilt"] / 2 and checks["reused"] < checks["rebuilt"] / 2


def _search_doomed(seen: list | None = None, **options) -> ForecastForesight:
    """A ForecastForesight with ``options`` consulted on DOOMED with do nothing as the default
    move, step after step, until its plan dies and one search runs (``seen``: emptied before
    each consult)."""
    env = _env(6, DOOMED)
    planner, grid = ForecastForesight(**options), env.grid_env
    planner.reset(0)
    for _ in range(3):
        noop = grid.action_space({})
        if seen is not None:
            seen.clear()
        planner.consult(grid.current_obs, lambda obs, noop=noop: noop)
        if planner.searches:
            break
        grid.step(noop)
    env.close()
    assert planner.searches == 1
    return planner


def test_a_ranked_search_predicts_only_the_rankers_first_splits(monkeypatch):
    """``rank_splits`` 2: each search node predicts 2 of the splits the unranked search
    predicts there (the root's: the same state)."""
    from hierzoo.actions.intents import Grounder

    predict_many, nodes = Grounder.predict_many, []

    def counting(self, obs, cands):
        nodes.append([c.action for c in cands if c.kind == "topology"])
        return predict_many(self, obs, cands)

    monkeypatch.setattr(Grounder, "predict_many", counting)
    splits = []
    for options in ({}, {"rank_splits": 2}):
        _search_doomed(nodes, **options)
        splits.append([n for n in nodes if n])
    assert len(splits[0][0]) > 2 and all(len(n) == 2 for n in splits[1])
    assert all(a in splits[0][0] for a in splits[1][0])
    with pytest.raises(ValueError, match="rank_splits"):
        ForecastForesight(rank_splits=0)


def test_enough_stops_a_node_at_its_first_surviving_rollout():
    full, first = _search_doomed(), _search_doomed(enough=1)
    assert first.rollouts < full.rollouts and first.simulations < full.simulations
    assert first.following and full.following  # both found a way out
    with pytest.raises(ValueError, match="enough"):
        ForecastForesight(enough=0)


def test_escalate_above_widens_the_default_move_only():
    """With ``rank_top`` 3, DOOMED's first step (in danger) costs the default move do nothing
    and the ranker's first 3; with ``escalate_above`` 0 the default move pays the whole list,
    and the look-ahead's continuation stays ranked (the checks cost the same)."""
    parts = []
    for options in ({}, {"escalate_above": 0.0}):
        env = _env(4, DOOMED)
        planner = ForecastForesight(rank_top=3, **options)
        planner.reset(0)
        planner.consult(env.grid_env.current_obs, planner.expert_move)
        env.close()
        parts.append(planner.flows_by_part)
    assert parts[0]["default"] == 4 < parts[1]["default"]
    assert parts[0]["check"] == parts[1]["check"] > 0
    with pytest.raises(ValueError, match="set rank_top too"):
        ForecastForesight(escalate_above=1.0)


def test_an_escalation_budget_spent_keeps_the_default_move_ranked():
    """``escalate_per_step`` 0: with nothing at the start the default move never escalates
    (do nothing and the ranker's first 3), with one flow at the start its first danger step
    does; ``escalation_flows`` counts what the escalation added."""
    defaults, added = [], []
    for start in (0.0, 1.0):
        env = _env(4, DOOMED)
        planner = ForecastForesight(rank_top=3, escalate_above=0.0, escalate_per_step=0.0,
                                    escalate_at_start=start)
        planner.reset(0)
        planner.consult(env.grid_env.current_obs, planner.expert_move)
        env.close()
        defaults.append(planner.flows_by_part["default"])
        added.append(planner.escalation_flows)
    assert defaults[0] == 4 and added[0] == 0
    assert defaults[1] == 4 + added[1] and added[1] > 0
    with pytest.raises(ValueError, match="set escalate_above too"):
        ForecastForesight(rank_top=3, escalate_per_step=0.1)
    with pytest.raises(ValueError, match="must be >= 0"):
        ForecastForesight(rank_top=3, escalate_above=1.0, escalate_per_step=-1.0)


def test_skip_below_reads_the_experts_own_prediction_of_its_move():
    """In danger the expert has predicted the move it returns: ``skip_below`` spends no
    flow of its own on it (the default move's flows are the whole step's)."""
    env = _env(4, DOOMED)
    planner = ForecastForesight(skip_below=10.0)
    planner.reset(0)
    planner.consult(env.grid_env.current_obs, planner.expert_move)
    env.close()
    parts = planner.flows_by_part
    assert parts["default"] > 1 and parts["check"] == 0 and planner.simulations == parts["default"]


def test_the_bounded_checkpoint_plays_the_lean_search_within_its_budgets():
    """``hier_forecast_bounded.pt``: the lean keys, escalations and the look-ahead under
    budgets, the planner's own move where no plan survives; played through the evaluation
    loop on DOOMED, it searches, and its escalations stay within their budget (plus the one
    list that may overrun it)."""
    spec = resolve_controller("hier+safer", CHECKPOINT_DIR / "hier_forecast_bounded.pt")
    planner = spec.make_planner()
    search = planner.forecast_search
    assert planner.policy_when_doomed and search.escalate_per_step == 0.2
    assert (search.flows_per_step, search.flows_at_start, search.retry_growth) == (10, 1000, 8)
    assert search.ranker.members == 1  # expert_ranker_v1.pt, the ranker it was measured with
    record = _play_guided(CHECKPOINT_DIR / "hier_forecast_bounded.pt", DOOMED, 6, planner)
    assert record["failure_mode"] != "error" and search.searches >= 1
    assert search.escalation_flows <= 24 + 0.2 * record["steps"] + 30  # one list may overrun


def test_the_lean_checkpoint_plays_its_keys():
    """``hier_forecast_lean.pt``: the ranked search with its lean keys, played through the
    evaluation loop (DOOMED, where it searches twice before the end at step 4)."""
    spec = resolve_controller("hier+safer", CHECKPOINT_DIR / "hier_forecast_lean.pt")
    planner = spec.make_planner()
    search = planner.forecast_search
    assert (search.rank_splits, search.enough, search.max_rollouts, search.retry_growth) == (6, 1, 16, 4)
    assert search.ranker.members == 1  # expert_ranker_v1.pt, pinned: its records replay
    record = _play_guided(CHECKPOINT_DIR / "hier_forecast_lean.pt", DOOMED, 6, planner)
    assert record["failure_mode"] != "error" and search.searches >= 1
    assert search.rollouts <= 16 * search.searches
    parts = planner.flows_by_part
    assert sum(parts.values()) == planner.simulations


def test_the_ranker_key_names_the_file_the_search_ranks_with(tmp_path):
    """``ranker``: a path (or a name in checkpoints/) read for ``rank_top`` and
    ``rank_splits``; a missing file or a ranker with nothing to rank is one clear error."""
    from hierzoo.agents.candidate_rows import CandidateRanker, save_ranker
    from hierzoo.agents.policy import CheckpointError

    save_ranker(tmp_path / "ens.pt", CandidateRanker(hidden=8, members=2))
    search = ForecastForesight(rank_top=3, rank_splits=6, escalate_above=1.0,
                               ranker=str(tmp_path / "ens.pt"))
    assert search.ranker.members == 2
    assert ForecastForesight(rank_top=3).ranker.members == 5  # the shipped ensemble
    assert ForecastForesight(rank_top=3, ranker="expert_ranker_v1.pt").ranker.members == 1
    with pytest.raises(CheckpointError, match="does not exist"):
        ForecastForesight(rank_top=3, ranker="no_such_ranker.pt")
    with pytest.raises(ValueError, match="rank_top or rank_splits"):
        ForecastForesight(ranker=str(tmp_path / "ens.pt"))
