"""jaxnav: a JAX-vectorised LiDAR navigation simulator and SAC/TD3 training pipeline."""

from jaxnav.config import EVAL_ENV, EnvConfig, reward_constants
from jaxnav.env import EnvParams, EnvState, NavEnv, make_env
from jaxnav.mapbank import MapBank
from jaxnav.maps import Map, MapError, load_map, save_map
from jaxnav.rewards import RewardInputs, get_reward, register_reward
from jaxnav.sim.lidar import decimate, lidar_scan

__all__ = [
    "EVAL_ENV",
    "EnvConfig",
    "EnvParams",
    "EnvState",
    "Map",
    "MapBank",
    "MapError",
    "NavEnv",
    "RewardInputs",
    "decimate",
    "get_reward",
    "lidar_scan",
    "load_map",
    "make_env",
    "register_reward",
    "reward_constants",
    "save_map",
]
