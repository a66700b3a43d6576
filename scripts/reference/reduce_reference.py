"""The numpy side of `exid bench reduce`: load the same npz, keep the rows whose state satisfies
one comparison (FEATURE OP VALUE), draw the same fraction uniformly, sort, and save an npz.
Prints one JSON line with the seconds of each phase."""

import argparse
import json
import operator
import re
import time

import numpy as np

parser = argparse.ArgumentParser()
parser.add_argument("--npz", required=True)
parser.add_argument("--column", type=int, required=True)
parser.add_argument("--op", required=True)
parser.add_argument("--value", type=float, required=True)
parser.add_argument("--fraction", type=float, required=True)
parser.add_argument("--out", required=True)
args = parser.parse_args()
compare = {">": operator.gt, ">=": operator.ge, "<": operator.lt, "<=": operator.le}[args.op]

t0 = time.perf_counter()
with np.load(args.npz) as archive:
    arrays = {name: archive[name] for name in archive.files}
t1 = time.perf_counter()
kept = np.flatnonzero(compare(arrays["observations"][:, args.column], np.float32(args.value)))
count = int(np.floor(args.fraction * len(kept)))
rows = np.sort(np.random.default_rng(0).choice(kept, size=count, replace=False))
reduced = {name: values[rows] for name, values in arrays.items()}
t2 = time.perf_counter()
np.savez(args.out, **reduced)
t3 = time.perf_counter()
print(json.dumps({"load": t1 - t0, "select": t2 - t1, "write": t3 - t2, "rows": int(count)}))
