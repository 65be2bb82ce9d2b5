"""Every benchmark figure the READMEs quote, from one command: `python benchmarks/run.py [--quick] [--gpu]`.

Runs the cases of `suite.py` (each in a fresh process: per core, pinned to one core, and on the whole machine),
the COPP protocol (`bench_copp.py`) and, with --first-call, the first calls (`bench_first_call.py`); with --gpu,
the GPU runs (`gpu_call_c.sh`, on a machine with a GPU). It writes the raw results under `results/raw/`, then
`results/summary.json` (rows {figure, value, unit, peer, peer_value, ratio, threads, device, commit, command})
and `results/summary.md`, and `results/scaling.png` (time per path against B and against N). Figures that this
run did not make (the GPU's, or the first calls with --quick) come from their committed raw results, with the
commit and command that made them.

--quick: B in {16, 256}, N up to 400, 3 repeats, 5 COPP paths (a few minutes here once jtotp's programs are in
its disk cache; the first run also compiles them).
"""

from __future__ import annotations

import argparse
import datetime
import importlib.metadata
import json
import os
import pathlib
import platform
import subprocess
import sys

HERE = pathlib.Path(__file__).parent
RESULTS = HERE / "results"
RAW = RESULTS / "raw"


def commit() -> str:
    try:
        sha = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=HERE, capture_output=True, text=True,
                             check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=HERE,
                               capture_output=True, text=True).stdout.strip()
        return sha + ("+changes" if dirty else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def machine() -> dict:
    cpu = platform.processor()
    try:
        cpu = next(line.split(":", 1)[1].strip() for line in open("/proc/cpuinfo") if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    versions = {}
    for dist in ("jtotp", "jax", "jaxlib", "mujoco", "mujoco-mjx", "highspy", "numpy", "scipy", "toppra", "copp-py"):
        try:
            versions[dist] = importlib.metadata.version(dist)
        except importlib.metadata.PackageNotFoundError:
            versions[dist] = None
    return dict(cpu=cpu, cores=os.cpu_count(), python=platform.python_version(), platform=platform.platform(),
                versions=versions, date=datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"))


def run_case(name: str, argv: list, sha: str) -> dict | None:
    """Runs `suite.py` with argv in a fresh process; its JSON result with the command and commit, or None if it
    failed."""
    out = RAW / f"{name}.json"
    cmd = [sys.executable, str(HERE / "suite.py"), *argv, "--out", str(out)]
    shown = "python benchmarks/suite.py " + " ".join(argv)
    print(f"== {name}: {shown}", flush=True)
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}  # the default configuration
    proc = subprocess.run(cmd, env=env)
    if proc.returncode != 0:
        print(f"   {name} failed (exit {proc.returncode})", flush=True)
        return None
    result = json.loads(out.read_text())
    result.update(command=shown, commit=sha)
    out.write_text(json.dumps(result, indent=1))
    return result


def plan(quick: bool) -> list:
    sizes = ["16", "256"] if quick else ["16", "64", "256", "1024"]
    grids = ["50", "100", "200", "400"] if quick else ["50", "100", "200", "400", "1000", "2000"]
    rep = ["--repeats", "3" if quick else "5"]
    cases = []
    for limits in ("torque", "kinematic"):
        for view, pin in (("core", ["--cores", "0"]), ("machine", [])):
            b = sizes if limits == "torque" or quick else ["16", "256", "1024"]
            cases.append((f"throughput_{limits}_{view}",
                          ["throughput", "--limits", limits, "--sizes", *b, *pin, *rep]))
    cases += [("latency", ["latency", "--cores", "0"]),
              ("scaling", ["scaling", "--cores", "0", "--grids", *grids, *rep]),
              ("gradient", ["gradient", "--sizes", "1", "16" if quick else "64", *rep])]
    return cases


def ms(stat: dict) -> float:
    return round(stat["median"], 3)


def rows_from(name: str, r: dict, sha: str, cpu: str) -> list:
    """summary.json rows of one suite result."""
    threads = 1 if r["pinned"] else len(r["cores"])
    base = dict(threads=threads, device=cpu, commit=sha, command=r["command"])
    rows = []
    if r["case"] == "throughput":
        view = "per core" if r["pinned"] else f"whole machine ({threads} cores; toppra: {threads} processes)"
        lim = "data-sheet v/a/torque, jerk 1000" if r["limits"] == "torque" else "v/a, jerk 1000"
        for x in r["rows"]:
            b = x["B"]
            tp = x["toppra"]["median"]
            rows.append(dict(figure=f"throughput, IPM, {lim}, B = {b}, {view}", value=ms(x["ipm"]), unit="ms/path",
                             peer="toppra (second order)", peer_value=round(tp, 3), ratio=round(tp / x["ipm"]["median"], 2),
                             spread=dict(ipm=x["ipm"], toppra=x["toppra"]),
                             T_over_peer=round(x["T_over_toppra"]["median"], 4), **base))
            if "ipm_processes" in x:  # jtotp as toppra's whole-machine view has it: a pool, one process per core
                n = x["ipm_processes_workers"]
                rows.append(dict(figure=f"throughput, IPM in {n} processes (one per core, workers=1, as toppra's "
                                        f"pool), {lim}, B = {b}, {view}", value=ms(x["ipm_processes"]),
                                 unit="ms/path", peer="toppra (second order)", peer_value=round(tp, 3),
                                 ratio=round(tp / x["ipm_processes"]["median"], 2),
                                 spread=dict(ipm_processes=x["ipm_processes"], toppra=x["toppra"]),
                                 T_over_peer=round(x["T_over_toppra"]["median"], 4), **base))
            if "highs" in x:
                rows.append(dict(figure=f"throughput, HiGHS, {lim}, B = {b}, {view}", value=ms(x["highs"]),
                                 unit="ms/path", peer="toppra (second order)", peer_value=round(tp, 3),
                                 ratio=round(tp / x["highs"]["median"], 2), **base))
                rows.append(dict(figure=f"IPM against HiGHS, {lim}, B = {b}, {view}", value=ms(x["ipm"]),
                                 unit="ms/path", peer="jtotp HiGHS backend", peer_value=ms(x["highs"]),
                                 ratio=round(x["highs"]["median"] / x["ipm"]["median"], 2),
                                 T_max_rel_diff=x["T_ipm_vs_highs_max_rel"], **base))
    elif r["case"] == "latency":
        for x in r["rows"]:
            extra = "; the paper's C++ solver: 7.5 ms at 20-30 grid points" if x["N"] == 30 else ""
            for label, key in ((f"default backend ({x['solver']})", "jtotp_ms"), ("HiGHS", "highs_ms")):
                rows.append(dict(figure=f"one-path latency, {label}, N = {x['N']}, v/a, jerk 1000 "
                                        f"(median of {x['paths']} paths"
                                        f"{' x ' + str(x['repeats']) + ' blocks' if 'repeats' in x else ''}{extra})",
                                 value=ms(x[key]), unit="ms", peer="toppra (second order)",
                                 peer_value=ms(x["toppra_ms"]), ratio=round(x["toppra_ms"]["median"] / x[key]["median"], 3),
                                 T_over_peer=round(x["T_over_toppra"]["median"], 4), **base))
    elif r["case"] == "scaling":
        for backend, p in r["exponent"].items():
            have = [x["N"] for x in r["rows"] if f"{backend}_ms" in x]
            span = f"N = {have[0]}-{have[-1]}"
            rows.append(dict(figure=f"N-scaling exponent, {backend}, {span} (time per path ~ N^p)", value=round(p, 3),
                             unit="p", peer=None, peer_value=None, ratio=None, **base))
    elif r["case"] == "gradient":
        for x in r["rows"]:
            rows.append(dict(figure=f"gradient, backward pass alone, B = {x['B']} (torque, jerk 500, HiGHS forward)",
                             value=ms(x["backward_ms"]), unit="ms", peer="forward pass (retime + dual LP)",
                             peer_value=ms(x["forward_ms"]),
                             ratio=round(x["backward_ms"]["median"] / x["forward_ms"]["median"], 3),
                             spread=dict(forward=x["forward_ms"], backward=x["backward_ms"]), **base))
            rows.append(dict(figure=f"gradient, first vjp step (compile included), B = {x['B']}", value=round(x["first_s"], 2),
                             unit="s", peer=None, peer_value=None, ratio=None, **base))
    return rows


def run_copp(quick: bool, sha: str) -> None:
    """COPP's protocol at 1000 intervals (`bench_copp.py`) into results/raw, with its command and commit."""
    n_paths = 5 if quick else 20
    cmd = f"python benchmarks/bench_copp.py --paths {n_paths} --n-grid 1000"
    print(f"== copp: {cmd}", flush=True)
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    if subprocess.run([sys.executable, str(HERE / "bench_copp.py"), "--paths", str(n_paths), "--n-grid", "1000",
                       "--out", str(RAW)], env=env).returncode == 0:
        path = RAW / "copp_n1000.json"
        path.write_text(json.dumps(dict(json.loads(path.read_text()), command=cmd, commit=sha), indent=1))


def copp_rows(cpu: str) -> list:
    path = RAW / "copp_n1000.json"
    if not path.is_file():
        return []
    result = json.loads(path.read_text())
    s, n_paths, cmd, sha = result["summary"], result["meta"]["paths"], result["command"], result["commit"]
    ref = s["TOPP3-SOCP"]
    rows = []
    for name, x in s.items():
        if not x["ms_per_path"] or name == "TOPP3-SOCP":
            continue
        rows.append(dict(figure=f"COPP protocol, 1000 intervals, {name} ({x['ok']}/{n_paths} OK)",
                         value=round(x["ms_per_path"], 2), unit="ms/path", peer="COPP TOPP3-SOCP",
                         peer_value=round(ref["ms_per_path"], 2), ratio=round(ref["ms_per_path"] / x["ms_per_path"], 2),
                         mean_T=x["mean_duration"], peer_mean_T=ref["mean_duration"], dense=x["worst_dense"],
                         peer_dense=ref["worst_dense"], threads=None, device=cpu, commit=sha, command=cmd))
    return rows


def first_call_rows(result: dict, sha: str, cpu: str) -> list:
    r = result["retime"]
    base = dict(threads=None, device=cpu, commit=sha, command=result["command"])
    d, h = r["default, empty cache"], r["highs, empty cache"]
    spread = "" if "runs" not in d else (
        f" (median of {len(d['runs'])} alternated runs, each on an empty cache: {d['wall_min_s']:.2f}-"
        f"{d['wall_max_s']:.2f} s; HiGHS {h['wall_min_s']:.2f}-{h['wall_max_s']:.2f} s)")
    return [dict(figure="first retime of 256 paths, fresh process, empty cache, default backend" + spread, unit="s",
                 value=round(r["default, empty cache"]["wall_s"], 2), peer="the same with backend='highs'",
                 peer_value=round(r["highs, empty cache"]["wall_s"], 2), ratio=round(1 / result["ratio_default_to_highs"], 3),
                 **base),
            dict(figure="first retime of 256 paths, second process on the filled cache", unit="s",
                 value=round(r["default, second process"]["wall_s"], 2), peer=None, peer_value=None, ratio=None, **base),
            *[row for second in (False, True) for name, case in GRADIENT_CASES
              if name + SECOND * second in result
              for row in gradient_rows(result[name + SECOND * second], case, base, second)]]


GRADIENT_CASES = (("gradient", ""),
                  ("gradient, active torque", " (path 5, half the torque limits: active torque rows)"))
SECOND = ", second process"  # bench_first_call's key suffix of a case's second process


def gradient_rows(g: dict, case: str, base: dict, second: bool = False) -> list:
    where = "second process on the filled cache (IPM forward)" if second else "fresh process, empty cache"
    return [dict(figure=f"first value_and_grad step, {where}{case}", unit="s",
                 value=round(g["first_s"], 2), peer=None, peer_value=None, ratio=None, **base),
            dict(figure=f"later value_and_grad steps (16, varying waypoints), median, {where}{case}", unit="s",
                 value=round(g["later_median_s"], 3), peer=None, peer_value=None, ratio=None, **base),
            dict(figure=f"later value_and_grad steps (16, varying waypoints), worst, {where}{case}", unit="s",
                 value=round(g["later_max_s"], 3), peer=None, peer_value=None, ratio=None, **base)]


def gpu_results(files) -> list:
    """bench_gpu.py's results among `files` (other JSON there, e.g. gpu_rows.json, is not a run)."""
    out = []
    for f in files:
        data = json.loads(f.read_text())
        if isinstance(data, dict) and "platform" in data and all("kind" in r for r in data.get("rows", [])):
            out.append(data)
    return out


def committed(path: pathlib.Path) -> dict | None:
    """A committed raw result and the commit that last changed it."""
    if not path.is_file():
        return None
    sha = subprocess.run(["git", "log", "-1", "--format=%h", "--", str(path)], cwd=HERE, capture_output=True,
                         text=True).stdout.strip()
    return dict(json.loads(path.read_text()), _commit=sha or "uncommitted")


def plot(results: dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_b, ax_n) = plt.subplots(1, 2, figsize=(11, 4.2))
    for name, r in results.items():
        if r and r["case"] == "throughput":
            view = "1 core" if r["pinned"] else "machine"
            bs = [x["B"] for x in r["rows"]]
            ax_b.plot(bs, [x["ipm"]["median"] for x in r["rows"]], "o-", label=f"jtotp IPM, {r['limits']}, {view}")
            ax_b.plot(bs, [x["toppra"]["median"] for x in r["rows"]], "s--", label=f"toppra, {r['limits']}, {view}")
    ax_b.set(xscale="log", yscale="log", xlabel="paths per call B", ylabel="ms per path", title="against B (N = 100)")
    ax_b.legend(fontsize=7)
    sc = results.get("scaling")
    if sc:
        for backend in ("highs", "ipm"):
            have = [x for x in sc["rows"] if f"{backend}_ms" in x]
            ax_n.plot([x["N"] for x in have], [x[f"{backend}_ms"] for x in have], "o-",
                      label=f"jtotp {backend} (p = {sc['exponent'][backend]:.2f})")
    ax_n.set(xscale="log", yscale="log", xlabel="grid intervals N", ylabel="ms per path",
             title="against N (16 paths, v/a/j, 1 core)")
    ax_n.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(RESULTS / "scaling.png", dpi=110)


def markdown(rows: list, meta: dict) -> str:
    lines = ["# Benchmark summary", "",
             f"Written by `{meta['command']}` at commit {meta['commit']}, {meta['machine']['date']}, on "
             f"{meta['machine']['cpu']} ({meta['machine']['cores']} cores). Each row names the commit it was measured "
             "at; its command is in summary.json.",
             "Ratios are the peer's time over jtotp's (above 1: jtotp faster), except 'backward pass alone' "
             "(backward over forward).", "",
             "| figure | value | unit | peer | peer value | ratio | threads | device | commit |",
             "|---|---|---|---|---|---|---|---|---|"]
    fmt = lambda v: "-" if v is None else (f"{v:g}" if isinstance(v, (int, float)) else str(v))
    for r in rows:
        lines.append("| " + " | ".join(fmt(r[k]) for k in ("figure", "value", "unit", "peer", "peer_value", "ratio",
                                                              "threads", "device", "commit")) + " |")
    return "\n".join(lines) + "\n"


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--gpu", action="store_true", help="also run the GPU cases here (needs a GPU)")
    ap.add_argument("--only", nargs="*", default=None, help="only these cases (names as in results/raw)")
    ap.add_argument("--summary", action="store_true", help="run nothing: the summary of the raw results there")
    ap.add_argument("--first-call", action="store_true", help="also rerun the first calls (bench_first_call.py, "
                                                              "fresh processes on an empty cache: about 4 minutes)")
    args = ap.parse_args()
    RAW.mkdir(parents=True, exist_ok=True)
    sha, meta_machine = commit(), machine()
    cpu = meta_machine["cpu"]
    rows, results = [], {}
    run = lambda name: not args.summary and (args.only is None or name in args.only)
    for name, argv in plan(args.quick):
        # a case not run now: its raw result of an earlier run, which names its commit
        results[name] = run_case(name, argv, sha) if run(name) else committed(RAW / f"{name}.json")
    for name, r in results.items():
        if r:
            rows += rows_from(name, r, r.get("commit") or r["_commit"], cpu)
    if run("copp"):
        run_copp(args.quick, sha)
    rows += copp_rows(cpu)
    if not args.summary and (args.first_call or (args.only is not None and "first_call" in args.only)):
        if subprocess.run([sys.executable, str(HERE / "bench_first_call.py"), "--out", str(RAW)]).returncode == 0:
            path = RAW / "first_call.json"
            path.write_text(json.dumps(dict(json.loads(path.read_text()), commit=sha), indent=1))
    fc = committed(RAW / "first_call.json") or committed(RESULTS / "first_call.json")
    if fc:
        rows += first_call_rows(fc, fc.get("commit") or fc["_commit"], cpu)
    ab = committed(RAW / "first_step_ab.json")  # `first_step_ab.py`, run by hand: a comparison of two commits
    if ab:
        n = len(ab["runs"]["new"])
        rows.append(dict(figure=f"first value_and_grad step, fresh process, empty cache (path 5, half the torque "
                                f"limits), median of {n} alternated against commit {ab['old']}", unit="s",
                         value=round(ab["first_median_s"]["new"], 2), peer=f"the same at {ab['old']}",
                         peer_value=round(ab["first_median_s"]["old"], 2),
                         ratio=round(ab["first_median_s"]["old"] / ab["first_median_s"]["new"], 3), threads=None,
                         device=cpu, commit=ab["new"], command=ab["command"]))
    gpu_files = sorted(RESULTS.glob("gpu_*.json"))
    if args.gpu:
        env = dict(os.environ, COMMIT=sha, OUT=str(RAW))
        subprocess.run(["bash", str(HERE / "gpu_call_c.sh")], env=env, check=False)
        gpu_files = sorted(RAW.glob("gpu_*.json"))
    sys.path.insert(0, str(HERE))
    from gpu_rows import rows_of

    for result in gpu_results(gpu_files):
        rows += list(rows_of(result))
    command = "python benchmarks/run.py" + (" --quick" if args.quick else "") + (" --gpu" if args.gpu else "") + \
        (" --summary" if args.summary else "") + \
        (" --first-call" if args.first_call else "") + \
        (" --only " + " ".join(args.only) if args.only else "")
    meta = dict(command=command, commit=sha, machine=meta_machine)
    (RESULTS / "summary.json").write_text(json.dumps(dict(meta=meta, rows=rows), indent=1))
    (RESULTS / "summary.md").write_text(markdown(rows, meta))
    plot(results)
    print(markdown(rows, meta))


if __name__ == "__main__":
    main()
