"""Task environments of the thesis (sparse Mountain Car, Half-Cheetah run/flip, point mass with wall)."""

from sb3_aif.envs.half_cheetah import HalfCheetahFlip, make_half_cheetah_flip, make_half_cheetah_run
from sb3_aif.envs.mountain_car import SparseMountainCar, make_sparse_mountain_car
from sb3_aif.envs.point_mass import PointMassWall, make_point_mass_wall
from sb3_aif.envs.registration import ENV_ENTRY_POINTS, register_envs
from sb3_aif.envs.wrappers import ActionRepeat

__all__ = [
    "ENV_ENTRY_POINTS",
    "ActionRepeat",
    "HalfCheetahFlip",
    "PointMassWall",
    "SparseMountainCar",
    "make_half_cheetah_flip",
    "make_half_cheetah_run",
    "make_point_mass_wall",
    "make_sparse_mountain_car",
    "register_envs",
]
