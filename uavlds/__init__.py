"""uavlds: cooperative multi-UAV logistics, from kinematic training to real flight stacks.

The world model, observation layout, env APIs and CLI live here; learners under
``uavlds.learn`` (the only place that imports torch).
"""

from uavlds.config import ConfigError, RewardConfig, WorldConfig, load_config, save_config
from uavlds.layout import ACTIONS, N_ACTIONS, ObservationLayout

__version__ = "0.1.0"

__all__ = [
    "ACTIONS",
    "N_ACTIONS",
    "ConfigError",
    "ObservationLayout",
    "RewardConfig",
    "WorldConfig",
    "load_config",
    "save_config",
]
