"""highway-env with flattened kinematics observations and its five meta-actions.

The whole config is given to `gym.make(id, config=...)` (and recorded by exid with every
dataset). Behaviour and random actions come from exid's own RNG: highway-env builds new space
objects on every reset, so seeding its action space covers one episode only.
"""

import gymnasium as gym
import highway_env  # noqa: F401  (registers the highway ids)
from gymnasium.wrappers import FlattenObservation


def make(env_id, config):
    return FlattenObservation(gym.make(env_id, config=config))
