"""The plain-Python side of `exid bench bridge`: the same seeded random-policy loop that exid runs
from Rust, in the venv's own interpreter, over the same adapter. Prints one JSON line."""

import argparse
import importlib.util
import json
import random
import time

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
actions = env.action_space.n
rng = random.Random(args.seed)

started = time.perf_counter()
observation, _ = env.reset(seed=args.seed)
for _ in range(args.steps):
    observation, reward, terminated, truncated, _ = env.step(rng.randrange(actions))
    if terminated or truncated:
        observation, _ = env.reset()
seconds = time.perf_counter() - started
print(json.dumps({"steps": args.steps, "seconds": seconds}))
