"""The CPU path's outputs for a comparison between two versions (issue #26: the GPU work must leave them as they
were). Run once per version, then compare:
  PYTHONPATH=<old checkout> python benchmarks/cpu_equality.py old.npz 200
  PYTHONPATH=<new checkout> python benchmarks/cpu_equality.py new.npz 200
  python benchmarks/cpu_equality.py --compare old.npz new.npz
Saves x, T, statuses and Newton steps of `retime(paths, limits, robot=robot, backend="ipm")` for B distinct
bench_gpu.py paths (bundled robot, data sheet, jerk 1000 and 100).
"""
import pathlib
import sys

import numpy as np

if sys.argv[1] == "--compare":
    a, b = np.load(sys.argv[2]), np.load(sys.argv[3])
    for k in a.files:
        print(k, a[k].shape, "bit-equal" if np.array_equal(a[k], b[k]) else f"differ: max {np.max(np.abs(a[k] - b[k]))}")
    sys.exit(0)

sys.path.insert(0, str(pathlib.Path(__file__).parent))
import bench_gpu as bg  # noqa: E402
import jtotp  # noqa: E402

print(jtotp.__file__)
robot = jtotp.Robot.default()
out = {}
for jerk in (1000.0, 100.0):
    paths = bg.random_paths(int(sys.argv[2]), 11)
    res = jtotp.retime(paths, bg.limits_of(robot, jerk), robot=robot, backend="ipm")
    out[f"x{jerk}"], out[f"T{jerk}"], out[f"st{jerk}"], out[f"it{jerk}"] = res.x, res.duration, res.status, res.iterations
np.savez(sys.argv[1], **out)
