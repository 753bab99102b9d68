"""hierzoo: hierarchical RL with runtime safety shielding for Grid2Op, as a PettingZoo AEC env.

    import hierzoo
    env = hierzoo.env(grid="l2rpn_case14_sandbox", shield="simulate", mode="hierarchical")
"""

import warnings

# grid2op warns at import that pandapower's backend lacks numba; hierzoo always runs on
# LightSimBackend, so the advice only clutters every process's output.
warnings.filterwarnings("ignore", message="Numba cannot be loaded", category=UserWarning)

from hierzoo.predict import grid2op_private  # noqa: E402

grid2op_private.check_versions()
grid2op_private.close_simulation_env_once()

from hierzoo.aec import env, raw_env  # noqa: E402
from hierzoo.grid.grids import available_grids, make_grid_env  # noqa: E402
from hierzoo.shields import SHIELDS, Shield, Verdict, make_shield  # noqa: E402

__all__ = ["SHIELDS", "Shield", "Verdict", "available_grids", "env", "make_grid_env",
           "make_shield", "raw_env"]
__version__ = "0.1.0"
