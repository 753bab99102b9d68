"""hierzoo: hierarchical RL with runtime safety shielding for Grid2Op, as a PettingZoo AEC env."""

from hierzoo.grids import available_grids, make_grid_env

__all__ = ["available_grids", "make_grid_env"]
__version__ = "0.1.0"
