#!/bin/bash
# Issue #26, GPU call A: environment; the baseline (the code of d16b66a: banded Cholesky in scans, rows packed in
# numpy); variants at B = 10000 (jerk 1000); one chunk of 100k paths; e2e and the JAX stage; a latency probe
# (the baseline's e2e is in gpu_call_b.sh).
# Needs COMMIT and OUT set and jtotp importable. Each step has its own time limit; results are written as they
# come, into $OUT and /tmp/res (which gpu_call_b.sh reads on the same machine).
set -x
mkdir -p /tmp/res
nvidia-smi -L
python3 -c "import jax, jtotp, mujoco, highspy; from mujoco import mjx; print(jax.__version__, jax.devices(), jtotp.__file__, mujoco.__version__)"
B="python3 benchmarks/bench_gpu.py --commit $COMMIT --out /tmp/res"
OLD='old={"solver": "scan"}'  # with --host-pack: the computation of d16b66a
timeout 60 $B --tag host --host 1000 10000 --jerks
timeout 120 $B --tag base --host-pack --sizes 1000 10000 --jerks 1000 100 --variant "$OLD"
cp /tmp/res/*.json $OUT/
timeout 225 $B --tag variants --sizes 10000 --jerks 1000 --variant 'cr={}' --variant "$OLD" \
   --variant 'u8={"solver": "scan", "unroll": 8}' --variant 'cr_s8={"share": 0.125}' --variant 'cr_s4={"share": 0.25}' \
   --e2e 10000 --highs 256 --jax-stage 10000 100000
cp /tmp/res/*.json $OUT/
timeout 80 $B --tag big --sizes 100000 --jerks 1000 --variant 'cr_big={"chunk": 100000}'
cp /tmp/res/*.json $OUT/
timeout 50 python3 benchmarks/gpu_probe.py --commit $COMMIT --out $OUT --sizes 10000 100000 --unrolls 1 8 101 --solvers _cr_band_solve --reps 5
ls -la $OUT
