"""hierzoo: hierarchical RL with runtime safety shielding for Grid2Op, as a PettingZoo AEC env.

    import hierzoo
    env = hierzoo.env(grid="l2rpn_case14_sandbox", shield="simulate", mode="hierarchical")
"""

from hierzoo.aec import env, raw_env
from hierzoo.grids import available_grids, make_grid_env
from hierzoo.shields import SHIELDS, Shield, Verdict, make_shield

__all__ = ["SHIELDS", "Shield", "Verdict", "available_grids", "env", "make_grid_env",
           "make_shield", "raw_env"]
__version__ = "0.1.0"
