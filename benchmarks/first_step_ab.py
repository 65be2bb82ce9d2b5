"""A first `value_and_grad(motion_time)` step, this checkout's `jtotp/` against an earlier commit's, alternated
(ABBA...) in fresh processes, each on an empty jtotp cache of its own: `bench_first_call.py`'s active-torque
case (bundled path 5, half the torque limits, jerk 1000, then 16 later steps on varying waypoints). For a change
that moves the first step by less than this machine's swings between runs.

Run: python benchmarks/first_step_ab.py [--old 2bcedfa] [--repeats 3]. The earlier commit's `jtotp/` is taken
with `git archive` into a temporary folder and put first on PYTHONPATH (the installed dependencies are this
environment's). Writes results/raw/first_step_ab.json.
"""

import argparse
import json
import pathlib
import statistics
import subprocess
import tempfile

import bench_first_call

HERE = pathlib.Path(__file__).parent
ROOT = HERE.parent


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--old", default="2bcedfa", help="the earlier commit")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--out", default=str(HERE / "results" / "raw"))
    args = parser.parse_args()
    new = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True,
                         check=True).stdout.strip()
    dirty = bool(subprocess.run(["git", "status", "--porcelain", "jtotp"], cwd=ROOT, capture_output=True,
                                text=True).stdout.strip())
    code = bench_first_call.GRADIENT.format(steps=16, path=5, scale=0.5)
    runs = {"new": [], "old": []}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = pathlib.Path(tmp)
        old_src = tmp / "old"
        old_src.mkdir()
        archive = subprocess.run(["git", "archive", args.old, "jtotp"], cwd=ROOT, capture_output=True, check=True)
        subprocess.run(["tar", "-x", "-C", str(old_src)], input=archive.stdout, check=True)
        sources = {"new": str(ROOT), "old": str(old_src)}
        for rep in range(args.repeats):
            for which in (("new", "old") if rep % 2 == 0 else ("old", "new")):
                cache = tmp / f"{which}-{rep}"
                # the child checks which jtotp it imported
                check = f"import jtotp; assert jtotp.__file__.startswith({sources[which]!r}), jtotp.__file__\n"
                r = bench_first_call.child(check + code, cache, {"PYTHONPATH": sources[which]}, cwd=tmp)
                later = sorted(r["later_s"])
                runs[which].append(dict(first_s=r["first_s"], later_median_s=later[len(later) // 2],
                                        later_max_s=later[-1], wall_s=r["wall_s"]))
                print(which, rep, runs[which][-1], flush=True)
                # its IPM compilation in the background (its command names the cache) stops before the next run
                subprocess.run(["pkill", "-f", str(cache)])
    summary = dict(
        case="value_and_grad(motion_time), bundled path 5, half the torque limits, jerk 1000; first step in a "
             "fresh process on an empty cache, then 16 steps",
        new=new + ("+uncommitted" if dirty else ""), old=args.old, runs=runs,
        first_median_s={k: statistics.median(r["first_s"] for r in v) for k, v in runs.items()},
        later_median_s={k: statistics.median(r["later_median_s"] for r in v) for k, v in runs.items()},
        command="python benchmarks/first_step_ab.py --old " + args.old + f" --repeats {args.repeats}")
    print(json.dumps({k: summary[k] for k in ("new", "old", "first_median_s", "later_median_s")}))
    out = pathlib.Path(args.out) / "first_step_ab.json"
    out.write_text(json.dumps(summary, indent=1))
    print(f"written to {out}")


if __name__ == "__main__":
    main()
