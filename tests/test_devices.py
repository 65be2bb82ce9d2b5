"""The JAX stages (MJX, the IPM) with the batch axis laid out over two devices equal one device's: each in a
fresh process whose host platform has 1 or 2 devices (`--xla_force_host_platform_device_count`, set in that
process's environment only)."""

import json
import os
import subprocess
import sys

import numpy as np

CODE = """
import json, numpy as np, jax, jtotp
from jtotp.examples import example_paths
robot = jtotp.Robot.default()
w = example_paths()[:8].copy()
w[3, 2, 0] = np.nan
with jax.enable_x64(True):
    mcg = robot._coefficients(*np.random.default_rng(0).normal(size=(3, 1024, 7)))
res = jtotp.retime(w, robot.limits, robot=robot, n_grid=30, backend="ipm")
print(json.dumps(dict(devices=jax.local_device_count(), spread=[len(mcg[0].sharding.device_set)],
                      m=np.asarray(mcg[0]).tolist(),
                      c=np.asarray(mcg[1]).tolist(), T=res.duration.tolist(), status=res.status.tolist(),
                      x=res.x.tolist())))
"""


def start(devices: int) -> subprocess.Popen:
    env = dict(os.environ, XLA_FLAGS=f"--xla_force_host_platform_device_count={devices}", JTOTP_CACHE_DIR="off")
    return subprocess.Popen([sys.executable, "-c", CODE], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)


def result(child: subprocess.Popen) -> dict:
    out, err = child.communicate(timeout=1200)
    assert child.returncode == 0, err[-3000:]
    return json.loads(out.strip().splitlines()[-1])


def test_two_devices_equal_one():
    children = [start(1), start(2)]  # at once: each compiles mostly on one core
    one, two = (result(c) for c in children)
    assert one["devices"] == 1 and one["spread"] == [1]
    assert two["devices"] == 2 and two["spread"] == [2]  # MJX's outputs lie on both devices
    for k in ("m", "c"):
        np.testing.assert_allclose(two[k], one[k], rtol=1e-12, atol=1e-12)
    assert two["status"] == one["status"] and one["status"][3] == 3  # the NaN path: INVALID_INPUT on both
    np.testing.assert_allclose(two["T"], one["T"], rtol=0, atol=1e-12)
    np.testing.assert_allclose(two["x"], one["x"], rtol=0, atol=1e-9)
