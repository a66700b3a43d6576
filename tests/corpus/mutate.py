"""Writes a damaged copy of an exid dataset (or teacher) for tests/corpus.rs: the arrays (or the manifest)
changed as a hostile user or a broken tool would, with the checksum recomputed so that only
exid's content checks stand between the damage and a learner.

    python mutate.py SOURCE_DIR OUT_DIR MUTATION
"""
import hashlib
import json
import shutil
import sys

import numpy as np

source, out, mutation = sys.argv[1:4]
shutil.copytree(source, out)

if mutation == "teacher-nan":
    # safetensors: an 8-byte little-endian header length, a JSON header, then the raw tensors.
    path = f"{out}/teacher.safetensors"
    data = bytearray(open(path, "rb").read())
    length = int.from_bytes(data[:8], "little")
    header = json.loads(data[8 : 8 + length])
    name = sorted(k for k, v in header.items() if k != "__metadata__" and v["dtype"] == "F32")[0]
    start, end = header[name]["data_offsets"]
    base = 8 + length
    data[base + start : base + end] = np.full((end - start) // 4, np.nan, dtype=np.float32).tobytes()
    open(path, "wb").write(bytes(data))
    sys.exit(0)
arrays = dict(np.load(f"{out}/transitions.npz"))
manifest = json.load(open(f"{out}/manifest.json"))

if mutation == "nan-observation":
    arrays["observations"][5, 2] = np.nan
elif mutation == "inf-observation":
    arrays["observations"][3, 0] = np.inf
elif mutation == "inf-next-observation":
    arrays["next_observations"][7, 1] = -np.inf
elif mutation == "nan-reward":
    arrays["rewards"][4] = np.nan
elif mutation == "action-7":
    arrays["actions"][9] = 7
elif mutation == "action-negative":
    arrays["actions"][0] = -1
elif mutation == "zero-rows":
    arrays = {name: value[:0] for name, value in arrays.items()}
    manifest["counts"] = {"transitions": 0, "episodes": 0}
elif mutation == "first-not-start":
    arrays["episode_starts"][0] = False
elif mutation == "negative-parent":
    arrays["parent_index"] = np.arange(len(arrays["rewards"]), dtype=np.int64) - 1
elif mutation == "env-mountaincar":
    manifest["env"]["id"] = "MountainCar-v0"
elif mutation == "env-unknown":
    manifest["env"]["id"] = "NoSuchEnv-v0"
elif mutation == "episodes-wrong":
    manifest["counts"]["episodes"] += 3
elif mutation == "transitions-wrong":
    manifest["counts"]["transitions"] += 1
elif mutation == "manifest-not-json":
    open(f"{out}/manifest.json", "w").write("{ not json")
    sys.exit(0)
elif mutation == "truncated-arrays":
    data = open(f"{out}/transitions.npz", "rb").read()
    open(f"{out}/transitions.npz", "wb").write(data[: len(data) // 2])
    sys.exit(0)
else:
    sys.exit(f"unknown mutation {mutation}")

np.savez(f"{out}/transitions.npz", **arrays)
digest = hashlib.sha256(open(f"{out}/transitions.npz", "rb").read()).hexdigest()
manifest["files"]["transitions.npz"] = digest
json.dump(manifest, open(f"{out}/manifest.json", "w"), indent=2)
