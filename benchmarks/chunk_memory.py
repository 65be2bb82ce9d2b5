# Memory of one vmapped chunk of the IPM (XLA buffer assignment on this backend): python benchmarks/chunk_memory.py
import sys, time, jax
sys.path.insert(0, __import__("os").path.dirname(__file__))
import bench_gpu as bg, jtotp
from jtotp import ipm
robot = jtotp.Robot.default()
for b in (500, 1000):
    arrays = ipm.pack(bg.problems(bg.random_paths(b, 3), bg.limits_of(robot, 1000.0), robot), device=False).arrays
    with jax.enable_x64(True):
        t0 = time.perf_counter()
        c = ipm._solve.lower(arrays, b, newton=200, outer=30, tol=1e-9, chunk=b, rows_per_node=8, unroll=1, share=None, solver="cr").compile()
        m = c.memory_analysis()
        print(b, "compile", round(time.perf_counter() - t0, 1), "temp MB", m.temp_size_in_bytes / 1e6, "arg MB", m.argument_size_in_bytes / 1e6, "out MB", m.output_size_in_bytes / 1e6, flush=True)
