"""MiniGrid as ExID used it: a flat 98-value image and three actions.

The observation is the first two channels (object type, colour) of the agent's 7x7 egocentric
view divided by 10, flattened so that index = (x * 7 + y) * 2 + channel. The agent sits at
x = 3, y = 6 facing up: the cell in front is obs[52], to its left obs[40], to its right obs[68].
Actions are restricted to {0: turn left, 1: turn right, 2: forward}.
"""

import gymnasium as gym
import minigrid  # noqa: F401  (registers the MiniGrid ids)
import numpy as np


class FlatImage(gym.ObservationWrapper):
    def __init__(self, env):
        super().__init__(env)
        self.observation_space = gym.spaces.Box(low=0.0, high=1.0, shape=(98,), dtype=np.float32)
        self.action_space = gym.spaces.Discrete(3)

    def observation(self, observation):
        image = observation["image"][:, :, :2]
        return (image.reshape(-1) / 10.0).astype(np.float32)


def make(env_id, config):
    return FlatImage(gym.make(env_id, **config))
