"""What jtotp does to the user's process, each in a fresh interpreter: importing and calling it changes no
`jax.config` value and no XLA_FLAGS; a second call of equal shapes compiles nothing; a second process loads
jtotp's programs from the disk cache instead of compiling them, with the same results; the IPM switches to its tuned
form once a process of jtotp's own has compiled it, and the default backend takes it then."""

import json
import os
import subprocess
import sys

import numpy as np

PRELUDE = """
import json, os, sys
import numpy as np, jax, jax.numpy as jnp
jax.config.update("jax_enable_x64", True)  # the user's choice, before jtotp
compiles = []
jax.monitoring.register_event_duration_secs_listener(
    lambda name, secs, **kw: compiles.append(name) if name == "/jax/core/compile/backend_compile_duration" else None)
"""

CALLS = """
import jtotp
from jtotp import _cache
from jtotp.examples import example_paths
robot = jtotp.Robot.default()
limits = robot.limits.replace(jerk=np.full(7, 1000.0), torque_rate=None)
paths = example_paths()[:3]
out = {}
for k, w in enumerate((paths, paths[::-1].copy())):  # equal shapes, other values
    before = len(compiles)
    res = jtotp.retime(w, limits, robot=robot, n_grid=30, backend="highs")
    out[f"retime_{k}"] = len(compiles) - before
    before = len(compiles)
    T, g = jax.value_and_grad(lambda v: jtotp.motion_time(v, limits, robot=robot, n_grid=30, backend="highs").sum())(
        jnp.asarray(w))
    out[f"gradient_{k}"] = len(compiles) - before
    out[f"T_{k}"], out[f"g_{k}"] = res.duration.tolist(), np.asarray(g).ravel().tolist()
jtotp.wait_compiled()  # what the gradient's first step began in the background (the spline's pull-back) is done
out["programs"] = _cache.COMPILED
"""


def run(code, cache):
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    env["JTOTP_CACHE_DIR"] = str(cache)
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=900)
    assert out.returncode == 0, out.stderr[-3000:]
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_import_and_calls_leave_the_process_as_it_was():
    """Also: bad limits are reported before anything is compiled (a fresh process, nothing compiled yet)."""
    code = PRELUDE + """
flags, config = os.environ.get("XLA_FLAGS"), {k: repr(v) for k, v in jax.config.values.items()}
import jtotp
try:
    jtotp.retime(np.zeros((2, 3, 7)), jtotp.Limits(velocity=-1.0), robot=jtotp.Robot.default())
except ValueError as e:
    bad = (str(e), len(compiles))
""" + CALLS + """
changed = sorted(k for k, v in jax.config.values.items() if config.get(k) != repr(v))
print(json.dumps({"flags": os.environ.get("XLA_FLAGS") == flags, "changed": changed, "bad": bad}))
"""
    out = run(code, "off")
    assert out["bad"][1] == 0 and "positive" in out["bad"][0], out["bad"]
    assert (out["flags"], out["changed"]) == (True, []), out


def test_second_calls_compile_nothing_and_a_second_process_loads_from_the_cache(tmp_path):
    code = PRELUDE + CALLS + "print(json.dumps(out))"
    first = run(code, tmp_path)
    # in one process: the second call of equal shapes (other path values) compiles nothing, retime or gradient
    assert first["retime_0"] > 0 and first["gradient_0"] > 0
    assert first["retime_1"] == 0 and first["gradient_1"] == 0, first
    assert "gradient" in first["programs"] and any(p.startswith("mjx") for p in first["programs"])
    assert "spline" not in first["programs"]  # the solver's spline is numpy's on a CPU: nothing to compile
    # each once: the pull-back that the gradient's first step prepares on a thread is not compiled again by it
    assert len(first["programs"]) == len(set(first["programs"])), first["programs"]
    assert any(p.endswith("-vjp") or "-vjp-" in p for p in first["programs"]), first["programs"]
    assert sorted(p.name.split("-")[0] for p in tmp_path.iterdir()) == sorted(n.split("-")[0] for n in first["programs"])
    # a second process compiles none of jtotp's programs: it loads them, and computes the same numbers
    second = run(code, tmp_path)
    assert second["programs"] == [], second["programs"]
    for k in ("T_0", "T_1", "g_0", "g_1"):
        np.testing.assert_array_equal(second[k], first[k])


def test_the_ipm_switches_to_its_tuned_form_compiled_by_a_process_of_its_own(tmp_path):
    """The IPM's tuned form (XLA's while loops compiled whole, `_xla.whole_loops`) is compiled by a background
    process of jtotp's own, with its flags in that process only; the user's process switches to it once it is on
    disk, and it gives the same motion times (to 1e-12, with the same Newton counts: loops compiled whole may
    round differently, seen 1 ulp) and statuses."""
    code = PRELUDE + """
import jtotp
from jtotp import _cache, ipm
from jtotp.examples import example_paths
robot = jtotp.Robot.default()
limits = robot.limits.replace(jerk=1000.0, torque_rate=None)
paths = example_paths()[:2]
call = lambda: jtotp.retime(paths, limits, robot=robot, backend="ipm", n_grid=20)
flags = os.environ.get("XLA_FLAGS")
plain = call()
forms = lambda: sorted(set(t for _, t in ipm._solve._executables.values()))
out = {"first": forms(), "programs": list(_cache.COMPILED)}
assert jtotp.wait_compiled(600), "the tuned form's compilation still runs after 600 s"
names = os.listdir(os.environ["JTOTP_CACHE_DIR"])
out["files"] = sorted(f.split("-")[0] + f.split(".", 1)[1] for f in names if f.startswith("ipm"))
tuned = call()
default = jtotp.retime(paths, limits, robot=robot, n_grid=20)  # a small batch: the IPM, its tuned form on disk
out.update(default="Newton" in default.message[0], after=forms(), same=float(np.max(np.abs(tuned.duration / plain.duration - 1))) <= 1e-12 and plain.iterations.tolist() == tuned.iterations.tolist(), ok=tuned.ok.tolist(),
           flags=os.environ.get("XLA_FLAGS") == flags)
print(json.dumps(out))
"""
    out = run(code, tmp_path)
    assert out["first"] == [False] and out["programs"].count("ipm") == 1, out
    assert out["files"] == ["ipmbin", "ipmtuned.bin"], out  # the plain and the tuned form; no marker left
    assert out["after"] == [True] and out["same"] and all(out["ok"]) and out["flags"] and out["default"], out


def test_an_infinite_tool_limit_in_a_gradient_after_a_process_that_filled_the_cache(tmp_path):
    """An infinite tool-speed or tool-acceleration limit is no limit: the motion time and its waypoint gradient are
    those without it, and finite (before: NaN, 0 x inf in the speed cap's derivative). In a second process, where
    MJX's coefficients come from the disk cache: there the tool site's program, compiled inside the gradient's rule,
    was called with too few inputs (a TypeError); infinite tool limits now need no tool terms."""
    fill = PRELUDE + """
import jtotp
from jtotp.examples import example_paths
robot = jtotp.Robot.default()
jtotp.retime(example_paths()[0], robot.limits, robot=robot, n_grid=30, backend="highs")
print(json.dumps({}))
"""
    grad = PRELUDE + """
import jtotp
from jtotp.examples import example_paths
robot = jtotp.Robot.default()
limits = robot.limits.replace(jerk=np.full(7, 1000.0), torque_rate=None)
w = jnp.asarray(example_paths()[0])
out = {}
cases = (("speed", limits.replace(tool_speed=np.inf)), ("acceleration", limits.replace(tool_acceleration=np.inf)),
         ("none", limits))
for name, lim in cases:
    T, g = jax.value_and_grad(lambda v: jtotp.motion_time(v, lim, robot=robot, n_grid=30, backend="highs"))(w)
    out[name] = [float(T)] + np.asarray(g).ravel().tolist()
print(json.dumps(out))
"""
    run(fill, tmp_path)
    out = run(grad, tmp_path)
    for kind in ("speed", "acceleration"):
        assert np.all(np.isfinite(out[kind])), (kind, out[kind])
        np.testing.assert_allclose(out[kind], out["none"], rtol=1e-12, atol=1e-15, err_msg=kind)
