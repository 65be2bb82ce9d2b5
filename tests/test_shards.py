"""A path's numbers do not depend on the batch it comes in (issue 25): the same paths retimed as one batch and as
shards of other sizes (so that they sit at other offsets of jtotp's fixed-size chunks) give bit-identical samples
and dynamics terms, and motion times equal to 1e-12 with equal statuses (`jtotp.distributed` relies on it)."""

import numpy as np
import pytest

import jtotp
from jtotp import samples
from jtotp.examples import example_paths

N_GRID = 50


@pytest.fixture(scope="module")
def robot():
    return jtotp.Robot.default()


@pytest.fixture(scope="module")
def paths():
    """256 bundled-robot paths (the examples with noise, the first of benchmarks/bench_ray.py's 1024: path 94's SLP
    amplified the rounding of its samples in a batch of 64 to 5e-11 s), one of them NaN."""
    rng = np.random.default_rng(0)
    base = example_paths()
    w = base[rng.integers(0, len(base), 1024)] + rng.normal(0.0, 0.05, (1024,) + base.shape[1:])
    w = w[:256].copy()
    w[77, 2, 3] = np.nan
    return w


def shards(n, size):
    return [slice(a, min(a + size, n)) for a in range(0, n, size)]


@pytest.mark.parametrize("size", [64, 100, 1])
def test_samples_do_not_depend_on_the_batch(robot, paths, size):
    """q, q', q'', m, c, g and the tool terms of each path, bitwise, in shards of 64, of 100 and one by one."""
    fields = lambda b: (b.q, b.dq, b.ddq) + b.dyn + b.tool
    whole, _ = samples.sample(paths, None, N_GRID, None, "not-a-knot", robot, True, tool=True)
    parts = shards(len(paths), size) if size > 1 else [slice(i, i + 1) for i in (0, 1, 63, 64, 100, 255)]
    for part in parts:
        shard, _ = samples.sample(paths[part], None, N_GRID, None, "not-a-knot", robot, True, tool=True)
        for a, b in zip(fields(shard), fields(whole)):
            np.testing.assert_array_equal(a, b[part])


def test_shards_retime_as_the_batch(robot, paths):
    """Motion times to 1e-12 s and statuses of shards of 64 and of 100 paths, against the whole batch (HiGHS, one
    thread, jerk and torque limits)."""
    limits = robot.limits.replace(jerk=1000.0, torque_rate=None)
    retime = lambda w: jtotp.retime(w, limits, robot=robot, n_grid=N_GRID, backend="highs", workers=1)
    whole = retime(paths)
    assert whole.ok.sum() == len(paths) - 1
    for size in (64, 100):
        parts = [retime(paths[part]) for part in shards(len(paths), size)]
        duration = np.concatenate([p.duration for p in parts])
        np.testing.assert_array_equal(np.concatenate([p.status for p in parts]), whole.status)
        ok = whole.ok
        error = np.max(np.abs(duration[ok] - whole.duration[ok]))
        assert error <= 1e-12, f"shards of {size}: max |dT| {error:.2e} s"
