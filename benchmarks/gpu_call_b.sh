#!/bin/bash
# Issue #26, GPU call B (right after gpu_call_a.sh, on the same machine): the best options of call A
# (gpu_pick.py; the defaults where they are best) against B (1k, 10k, 100k) and N (50-2000), both jerks,
# e2e with T against HiGHS on 256 paths; the baseline's e2e (the code of d16b66a). Needs COMMIT and OUT set.
set -x
BEST=$(python3 benchmarks/gpu_pick.py /tmp/res || echo '{}')
echo "best: $BEST"
B="python3 benchmarks/bench_gpu.py --commit $COMMIT --out $OUT --variant best=$BEST"
timeout 250 $B --tag final --sizes 1000 10000 100000 --e2e 10000 --highs 256 --jax-stage 100000
timeout 160 $B --tag grids --jerks --grids 50 100 200 500 1000 2000 --grid-paths 1000
timeout 110 $B --tag e2e100k --jerks 1000 --e2e 100000 --highs 0
timeout 50 python3 benchmarks/bench_gpu.py --commit $COMMIT --out $OUT --tag e2e_base --host-pack --e2e 10000 \
   --jerks 1000 --highs 0 --variant 'old={"solver": "scan"}'
ls -la $OUT
