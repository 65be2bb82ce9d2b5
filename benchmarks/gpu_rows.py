"""Rows for results/summary.json from bench_gpu.py results: python benchmarks/gpu_rows.py RESULT.json... > OUT.

One row per measured figure: {figure, value, unit, peer, peer_value, ratio, threads, device, commit, command}
(peer fields null), e.g. figure "GPU end to end, jerk 1000, B = 10000, chunks of 1000, paths of seed 101" in
paths/s. Rows of a variant other than the defaults or the chosen options ("best") name it, GPU rows of the IPM
name the paths per chunk in effect, and every row its path set's seed; rows with an error or with paths not OK
are left out.
"""
import json
import sys

KIND = {"e2e": "{} end to end", "ipm": "{} IPM stage", "jax": "{} JAX stage", "host": "{} host stages alone"}


def seeds(result):
    """The seed of each row's path set: its own `seed`, else (runs before bench_gpu.SEED) the one that run drew,
    100 for the JAX stage and one more for every other measured set, in the order of the rows."""
    drawn = 100
    for r in result["rows"]:
        if "seed" not in r and "kind" not in r:  # an old error row of the JAX or host stage: its draw is unknown
            raise ValueError(f"{result['command']}: a row without its kind or seed; the later rows' seeds are unknown")
        drawn += r.get("kind") != "jax"
        yield r.get("seed", 100 if r.get("kind") == "jax" else drawn)


def rows_of(result):
    for r, seed in zip(result["rows"], seeds(result)):
        if "error" in r or r.get("ok", r["B"]) != r["B"]:
            continue
        parts = [KIND[r["kind"]].format("GPU" if result.get("platform") == "gpu" else result.get("platform", "?").upper())]
        opts = {k: v for k, v in r.get("opts", {}).items() if k != "chunk"}  # the chunk is its own part below
        if r.get("variant") not in (None, "default", "best", "cr") and (opts or r.get("host_pack")):
            parts[0] += f" ({r['variant']}: {json.dumps(opts)}{', rows packed in numpy' if r.get('host_pack') else ''})"
        if "jerk" in r and r["kind"] != "host":
            parts.append(f"jerk {r['jerk']:g}")
        parts.append(f"B = {r['B']}")
        if r["N"] != 100 or "--grids" in result["command"]:  # an N sweep's rows all name their N
            parts.append(f"N = {r['N']}")
        if r["kind"] in ("ipm", "e2e") and result.get("platform") == "gpu":  # the chunk in effect (GPU_CHUNK then)
            parts.append(f"chunks of {min(r.get('opts', {}).get('chunk') or result['defaults']['GPU_CHUNK'], r['B'])}")
        parts.append(f"paths of seed {seed}")  # the same B or N on another seed is another set of problems
        yield dict(figure=", ".join(parts), value=round(r["paths_per_s"], 1), unit="paths/s", peer=None,
                   peer_value=None, ratio=None, threads=None, device=result["device"], commit=result["commit"],
                   command=result["command"])


if __name__ == "__main__":
    print(json.dumps([row for f in sys.argv[1:] for row in rows_of(json.load(open(f)))], indent=1))
