"""Locked forced outages: lines that are out from the first observation and stay out.

An ``"init state"`` disconnection alone is not a forced outage: the very next action may
reconnect the line, and a reconnecting agent then survives every "stress" case. Here the
line is taken out at reset by ``"init state"`` (so the first observation already has it
out) and an opponent attack on the same lines, lasting until the end of the episode, keeps
it out: grid2op puts attacked lines on a reconnection cooldown covering the attack, so a
reconnection is illegal, and the attack is re-applied at every step anyway.

Two traps this module avoids (measured on grid2op 1.12.6): grid2op resets the opponent only after the
``"init ts"`` fast-forward, so an attack still running from the previous episode would be
replayed during the fast-forward; and an opponent that attacks "at its first call" would
fire during that fast-forward. So the opponent space drops any running attack at the very
first (reset) step of every episode, the opponent disarms itself on reset, and
:func:`reset_with_outage` arms it only after ``env.reset`` has returned.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from grid2op.Action import PowerlineSetAction
from grid2op.Environment import BaseEnv
from grid2op.Exceptions import Grid2OpException
from grid2op.Observation import BaseObservation
from grid2op.Opponent import BaseActionBudget, BaseOpponent, OpponentSpace

from hierzoo import _grid2op

#: Upper bound on an attack's duration (steps). It only has to exceed any episode length:
#: the attack itself lasts exactly the episode's remaining steps.
MAX_ATTACK_DURATION: int = 1_000_000
#: Cost of an attack is (lines attacked) per step; this allows 1000 lines for the bound above.
_BUDGET: float = float(MAX_ATTACK_DURATION) * 1000.0


class InfeasibleOutageError(ValueError):
    """The asked outage cannot even start: reset fails (e.g. the outage islands the grid).

    Such a case says nothing about a controller and must be reported apart.
    """


class OutageCascadeError(InfeasibleOutageError):
    """The outage trips other lines already at reset, so the episode cannot start as asked.

    Protections act within the reset's own power flow: a line pushed above the hard
    overflow threshold (case14: line 9's outage sends line 13 above 2.0) is disconnected
    before the first observation. That first observation is then not "exactly the intended
    lines out". Pass ``allow_cascade=True`` to accept it (the tripped lines are not locked).
    """

    def __init__(self, message: str, tripped: list[int]) -> None:
        super().__init__(message)
        self.tripped = tripped


class LockedOutageOpponent(BaseOpponent):
    """Attacks exactly the armed lines, for the rest of the episode; never attacks unarmed.

    Armed by :func:`reset_with_outage` after the reset; disarmed by every reset, so an
    outage never outlives its episode.
    """

    def __init__(self, action_space: Any) -> None:
        super().__init__(action_space)
        self._lines: list[int] = []
        self._duration = 0

    @property
    def lines(self) -> list[int]:
        """Line ids currently locked out (empty when disarmed)."""
        return list(self._lines)

    def arm(self, lines: list[int], duration: int) -> None:
        """Lock these lines out from the next step for ``duration`` steps (the episode's rest).

        The duration is given here because the observation grid2op hands the opponent at
        the first step after an ``"init ts"`` reset is stale (it still counts the skipped
        steps), so it cannot tell how long the episode still runs.
        """
        self._lines = sorted({int(line) for line in lines})
        self._duration = int(np.clip(duration, 1, MAX_ATTACK_DURATION))

    def disarm(self) -> None:
        """Stop asking for new attacks (a running one is cleared by the space's reset)."""
        self._lines = []
        self._duration = 0

    def reset(self, initial_budget: float) -> None:
        """Called by grid2op at every reset: an outage belongs to one episode only."""
        self.disarm()

    def attack(
        self,
        observation: BaseObservation,
        agent_action: Any,
        env_action: Any,
        budget: float,
        previous_fails: bool,
    ) -> tuple[Any, int]:
        """Attack the armed lines until the episode's last step.

        Consulted only when no attack runs: at the first step, and again only if grid2op
        refused or ended the attack, in which case it is renewed for the episode's rest.
        """
        if not self._lines or observation is None:
            return None, 0
        attack = self.action_space({"set_line_status": [(line, -1) for line in self._lines]})
        duration, self._duration = self._duration, 0
        if duration <= 0:  # a renewal: this step's observation is fresh
            duration = int(observation.max_step) - int(observation.current_step)
        return attack, int(np.clip(duration, 1, MAX_ATTACK_DURATION))

    def get_state(self) -> tuple[list[int], int]:
        """State for ``env.copy()``: the armed lines and the pending first duration."""
        return list(self._lines), self._duration

    def set_state(self, my_state: tuple[list[int], int] | None) -> None:
        """Restore the armed state (``None`` when copied from a fresh opponent)."""
        lines, duration = my_state if my_state is not None else ([], 0)
        self._lines, self._duration = list(lines), int(duration)


class LockedOutageSpace(OpponentSpace):
    """Opponent space that forgets any running attack when a new episode starts.

    grid2op's first step of every reset (the one that loads the initial state) passes no
    observation to the opponent space; the stock space only skips that step, and keeps the
    previous episode's attack running into the ``"init ts"`` fast-forward. This one resets.
    """

    def attack(self, observation: Any, agent_action: Any, env_action: Any) -> tuple[Any, int]:
        if observation is None:
            self.reset()
            return None, 0
        return super().attack(observation, agent_action, env_action)


def locked_outage_make_kwargs() -> dict[str, Any]:
    """``grid2op.make`` kwargs installing the (disarmed) locked-outage opponent.

    Cooldown 0 lets the opponent be consulted as soon as no attack runs; the budget and the
    maximum duration are large enough for any episode length and line count.
    """
    return {
        "opponent_space_type": LockedOutageSpace,
        "opponent_class": LockedOutageOpponent,
        "opponent_action_class": PowerlineSetAction,
        "opponent_budget_class": BaseActionBudget,
        "opponent_init_budget": _BUDGET,
        "opponent_budget_per_ts": 0.0,
        "opponent_attack_duration": MAX_ATTACK_DURATION,
        "opponent_attack_cooldown": 0,
        "kwargs_opponent": {},
    }


def has_locked_outages(env: BaseEnv) -> bool:
    """Was ``env`` built to lock outages (``make_grid_env(..., locked_outages=True)``)?"""
    return isinstance(_grid2op.opponent(env), LockedOutageOpponent)


def _opponent(env: BaseEnv) -> LockedOutageOpponent:
    opponent = _grid2op.opponent(env)
    if not isinstance(opponent, LockedOutageOpponent):
        raise TypeError(
            "this env has no locked-outage opponent: build it with "
            "make_grid_env(..., locked_outages=True) or grid2op.make(..., "
            "**locked_outage_make_kwargs())"
        )
    return opponent


def reset_with_outage(
    env: BaseEnv,
    lines: list[int],
    options: dict[str, Any] | None = None,
    *,
    allow_cascade: bool = False,
) -> BaseObservation:
    """Reset ``env`` with ``lines`` out from the first observation and locked all episode.

    ``options`` are grid2op reset options (``"time serie id"``, ``"init ts"``,
    ``"max step"``, ...); an ``"init state"`` in them is not allowed (this function owns
    it). With ``lines=[]`` this is a plain reset with the opponent disarmed. The first
    observation already shows the locked lines on cooldown, so ``obs.simulate`` and legality
    checks of step 1 agree with the lock.

    Raises :class:`InfeasibleOutageError` if reset fails with the outage (islanding), and
    its subclass :class:`OutageCascadeError` if the first observation has other lines out
    than those asked (lines in maintenance at the start excepted), unless ``allow_cascade``.
    """
    opponent = _opponent(env)
    lines = sorted({int(line) for line in lines})
    bad = [line for line in lines if not 0 <= line < env.n_line]
    if bad:
        raise ValueError(f"line ids {bad} out of range: the grid has {env.n_line} lines")
    opts = dict(options or {})
    if "init state" in opts:
        raise ValueError('reset_with_outage sets "init state" itself; do not pass it')
    opponent.disarm()
    _grid2op.reset_opponent(env)  # belt and braces: no attack survives a reset
    if lines:
        opts["init state"] = {"set_line_status": [(line, -1) for line in lines]}
    try:
        obs = env.reset(options=opts)
    except Grid2OpException as exc:
        if not lines:
            raise
        raise InfeasibleOutageError(
            f"outage of line(s) {lines} ({', '.join(env.name_line[lines])}) is infeasible: "
            f"reset fails with it (the grid is most likely islanded): {' '.join(str(exc).split())[:160]}"
        ) from exc
    if not lines:
        return obs
    in_maintenance = (obs.time_next_maintenance == 0) & (obs.duration_next_maintenance > 0)
    tripped = sorted(set(np.flatnonzero(~obs.line_status & ~in_maintenance)) - set(lines))
    if tripped and not allow_cascade:
        tripped = [int(line) for line in tripped]
        raise OutageCascadeError(
            f"outage of line(s) {lines} trips line(s) {tripped} "
            f"({', '.join(env.name_line[tripped])}) already at reset (overflow protection)",
            tripped,
        )
    remaining = int(np.clip(obs.max_step - obs.current_step, 1, MAX_ATTACK_DURATION))
    opponent.arm(lines, remaining)
    return _grid2op.lock_line_cooldowns(env, lines, remaining)
