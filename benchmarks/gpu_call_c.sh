#!/bin/bash
# Issue #26, one-call GPU run (when the device time left allows a single call of 10 minutes): issue 26's must-show
# figures with the default accelerator options (block cyclic reduction), the old banded scans beside them at
# B = 10000, and the N sweep. Needs COMMIT and OUT set and jtotp importable. Each step has its own time limit;
# each writes its JSON into $OUT as it finishes.
set -x
nvidia-smi -L
python3 -c "import jax, jtotp, mujoco, highspy; print(jax.__version__, jax.devices(), mujoco.__version__)"
B="python3 benchmarks/bench_gpu.py --commit $COMMIT --out $OUT"
timeout 290 $B --tag final --sizes 1000 10000 100000 --jerks 1000 100 --e2e 10000 --highs 256 --jax-stage 10000 100000
timeout 80 $B --tag scan --sizes 10000 --jerks 1000 --variant 'scan={"solver": "scan"}'
timeout 120 $B --tag grids --jerks --grids 50 100 200 500 1000 2000 --grid-paths 1000
ls -la $OUT
