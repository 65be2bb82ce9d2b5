"""Prints the IpmBackend options (JSON) that gave the most paths/s at B = 10000, jerk 1000, in the bench_gpu
results of a directory (gpu_call_a.sh's), with chunk 100000 if the chunk of 100k paths was faster still."""
import glob
import json
import sys

rows = [r for f in glob.glob(f"{sys.argv[1]}/gpu_*.json") for r in json.load(open(f))["rows"]]
ipm = [r for r in rows if r.get("kind") == "ipm" and "error" not in r and r["ok"] == r["B"]]
at = [r for r in ipm if r["B"] == 10000 and r["jerk"] == 1000.0]
best = max(at, key=lambda r: r["paths_per_s"]) if at else {"opts": {}, "paths_per_s": 0}
opts = dict(best["opts"])
big = [r for r in ipm if r["B"] == 100000]
if big and max(r["paths_per_s"] for r in big) > best["paths_per_s"]:
    opts["chunk"] = 100000
print(json.dumps(opts, separators=(",", ":")))  # no spaces: one shell word
