"""The accelerator's way checked on a CPU (issue #26): one vmapped chunk of B distinct paths (bench_gpu.py's),
block cyclic reduction (the GPU default) against the banded Cholesky scans, and both against HiGHS (T), jerk 1000
and 100. python benchmarks/gpu_cpu_check.py 256 -> results/gpu_cpu_check.json
"""
import json, pathlib, sys, time
import numpy as np
sys.path.insert(0, str(pathlib.Path(__file__).parent))
import bench_gpu as bg, jtotp
from jtotp import ipm
robot = jtotp.Robot.default()
B = int(sys.argv[1])
rows = []
for jerk in (1000.0, 100.0):
    lim = bg.limits_of(robot, jerk)
    paths = bg.random_paths(B, 21 if jerk == 1000 else 22)
    h = jtotp.retime(paths, lim, robot=robot, backend="highs")
    res = {}
    for solver in ("cr", "scan"):
        t0 = time.perf_counter()
        res[solver] = jtotp.retime(paths, lim, robot=robot, backend=ipm.IpmBackend(chunk=B, solver=solver))
        print(solver, jerk, "s", time.perf_counter() - t0, flush=True)
    c, s = res["cr"], res["scan"]
    both = h.ok & c.ok
    row = dict(jerk=jerk, B=B, highs_ok=int(h.ok.sum()), cr_ok=int(c.ok.sum()), scan_ok=int(s.ok.sum()),
               same_status=bool(np.array_equal(c.status, s.status)),
               cr_vs_scan_max_rel_T=float(np.max(np.abs(c.duration / s.duration - 1))),
               cr_vs_scan_max_abs_x=float(np.max(np.abs(c.x - s.x))),
               same_newton=int(np.sum(c.iterations == s.iterations)),
               cr_vs_highs_max_rel_T=float(np.max(np.abs(c.duration[both] / h.duration[both] - 1))),
               scan_vs_highs_max_rel_T=float(np.max(np.abs(s.duration[both] / h.duration[both] - 1))))
    print(json.dumps(row), flush=True)
    rows.append(row)
out = dict(device="cpu", command="python " + " ".join(sys.argv), commit=sys.argv[2] if len(sys.argv) > 2 else None, rows=rows)
(pathlib.Path(__file__).parent / "results" / "gpu_cpu_check.json").write_text(json.dumps(out, indent=1))
