"""gymnasium's classic-control and Box2D environments, unchanged."""

import gymnasium as gym


def make(env_id, config):
    return gym.make(env_id, **config)
