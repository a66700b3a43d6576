"""The plain-Python side of `exid bench bridge`: the same seeded random-policy loop that exid runs
from Rust, in the venv's own interpreter, over the same adapter. Prints one JSON line."""

import argparse
import importlib.util
import json
import random
import time

import numpy as np

parser = argparse.ArgumentParser()
parser.add_argument("--adapter", required=True)
parser.add_argument("--factory", default="make")
parser.add_argument("--env", required=True)
parser.add_argument("--config", default="{}")
parser.add_argument("--steps", type=int, required=True)
parser.add_argument("--seed", type=int, default=0)
args = parser.parse_args()

spec = importlib.util.spec_from_file_location("adapter", args.adapter)
adapter = importlib.util.module_from_spec(spec)
spec.loader.exec_module(adapter)
env = getattr(adapter, args.factory)(args.env, json.loads(args.config))
rng = random.Random(args.seed)
if hasattr(env.action_space, "n"):
    actions = env.action_space.n
    draw = lambda: rng.randrange(actions)
else:
    # A Box: uniform values, passed as a float32 array as exid's bridge passes them.
    low, high = env.action_space.low.tolist(), env.action_space.high.tolist()
    draw = lambda: np.asarray([l + (h - l) * rng.random() for l, h in zip(low, high)], dtype=np.float32)

started = time.perf_counter()
observation, _ = env.reset(seed=args.seed)
for _ in range(args.steps):
    observation, reward, terminated, truncated, _ = env.step(draw())
    if terminated or truncated:
        observation, _ = env.reset()
seconds = time.perf_counter() - started
print(json.dumps({"steps": args.steps, "seconds": seconds}))
