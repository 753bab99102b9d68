"""A custom shield in a few lines: veto anything predicted above a tighter ρ limit,
and never disconnect a line that carries little flow (it would not relieve anything).

    python examples/custom_shield.py
"""

import argparse

import numpy as np

import hierzoo
from hierzoo.predict.simulation import predict
from hierzoo.shields import Shield, Verdict, is_do_nothing


class CautiousShield(Shield):
    name = "cautious"

    def __init__(self, rho_max: float = 0.9):
        self.rho_max = rho_max

    def check(self, obs, proposal):
        pred, sims = self.predict(obs, proposal)  # reuses the grounding's simulation if any
        pointless = proposal.kind == "disconnect_line" and obs.rho[proposal.target] < 0.3
        if is_do_nothing(proposal.action) or (pred.ok and pred.max_rho <= self.rho_max
                                              and not pointless):
            return Verdict(proposal.action, False, False, pred.max_rho, pred.max_rho, sims)
        fallback = predict(obs, self.fallback())
        return Verdict(self.fallback(), True, False, pred.max_rho, fallback.max_rho, sims + 1)


argparse.ArgumentParser(description=__doc__.splitlines()[0]).parse_args()  # --help, no options
env = hierzoo.env(grid="l2rpn_case14_sandbox", mode="flat", shield=CautiousShield(), max_steps=20)
env.reset(seed=0)
rng = np.random.default_rng(0)
for _agent in env.agent_iter():
    obs, _, term, trunc, _ = env.last()
    action = None if term or trunc else int(rng.choice(np.flatnonzero(obs["action_mask"])))
    env.step(action)
raw = env.unwrapped
print(f"{raw.steps} steps with {raw.shield!r}: {raw.failure_mode}")
