#!/bin/bash
# Issue #26, first GPU call: environment, baseline (unchanged defaults, rows packed in numpy), variants with e2e
# and the JAX stage, one chunk of 100k paths, the baseline e2e, a latency probe. Needs COMMIT and OUT set and
# jtotp importable. Each step has its own time limit; every result is written as it comes.
set -x
nvidia-smi -L
python3 -c "import jax, jtotp, mujoco, highspy; from mujoco import mjx; print(jax.__version__, jax.devices(), jtotp.__file__, mujoco.__version__)"
B="python3 benchmarks/bench_gpu.py --commit $COMMIT --out $OUT"
timeout 140 $B --tag base --host-pack --sizes 1000 10000 --jerks 1000 100
timeout 170 $B --tag variants --sizes 10000 --jerks 1000 --variant 'cr={"solver": "cr"}' --variant 'u8={"unroll": 8}' \
   --variant 'cr_s4={"solver": "cr", "share": 0.25}' --variant 'dev={}' --e2e 10000 --highs 256 --jax-stage 10000 100000
timeout 80 $B --tag big --sizes 100000 --jerks 1000 --variant 'cr_big={"solver": "cr", "chunk": 100000}'
timeout 50 $B --tag e2e_base --host-pack --e2e 10000 --jerks 1000 --highs 0
timeout 80 python3 benchmarks/gpu_probe.py --commit $COMMIT --out $OUT --sizes 10000 100000 --unrolls 1 8 101 --solvers _cr_band_solve --reps 5
ls -la $OUT
