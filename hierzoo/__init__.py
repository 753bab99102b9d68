"""hierzoo: hierarchical RL with runtime safety shielding for Grid2Op, as a PettingZoo AEC env.

    import hierzoo
    env = hierzoo.env(grid="l2rpn_case14_sandbox", shield="simulate", mode="hierarchical")

The public face: the env (:func:`env`, :class:`raw_env`; the planners' parallel face
:func:`parallel_env`), the two protocols (:class:`Shield`
with :class:`Verdict` and :data:`SHIELDS`; :class:`Planner` with :class:`PlannerContext`),
the grid2op agent (:class:`HierzooAgent`) and the registry of controllers
(:mod:`hierzoo.controllers`). Importing it loads neither torch nor cvxpy nor ray: the
planners that need them import them when made.
"""

import warnings

# grid2op warns at import that pandapower's backend lacks numba; hierzoo always runs on
# LightSimBackend, so the advice only clutters every process's output.
warnings.filterwarnings("ignore", message="Numba cannot be loaded", category=UserWarning)

from hierzoo import _grid2op  # noqa: E402

_grid2op.check_versions()
_grid2op.close_simulation_env_once()

from hierzoo.aec import env, raw_env  # noqa: E402
from hierzoo.grid.grids import available_grids, make_grid_env  # noqa: E402
from hierzoo.grid2op_agent import HierzooAgent  # noqa: E402
from hierzoo.parallel import parallel_env  # noqa: E402
from hierzoo.planner import Planner, PlannerContext  # noqa: E402
from hierzoo.shields import SHIELDS, Shield, Verdict, make_shield  # noqa: E402

__all__ = ["SHIELDS", "HierzooAgent", "Planner", "PlannerContext", "Shield", "Verdict",
           "available_grids", "env", "make_grid_env", "make_shield", "parallel_env", "raw_env"]
__version__ = "0.1.0"
