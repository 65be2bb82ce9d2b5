"""The command line end to end in a temporary folder: demo, retime (each format, read back by plain readers), plot
(each result kind), joint ranges, exit codes and messages."""

import csv
import json
import subprocess
import sys

import numpy as np
import pytest
import scipy.interpolate

import jtotp
from jtotp.cli import main
from jtotp.examples import example_paths
from reference import spline_derivatives

RATE, N_GRID = 250.0, 40
FORMATS = ("npz", "json", "csv")


@pytest.fixture
def inputs(tmp_path):
    rng = np.random.default_rng(0)
    np.savez(tmp_path / "paths.npz", waypoints=rng.uniform(-1, 1, (3, 5, 7)))
    (tmp_path / "one.json").write_text(json.dumps({"waypoints": rng.uniform(-1, 1, (4, 2)).tolist()}))
    bad = rng.uniform(-1, 1, (2, 4, 2))
    bad[1, 1, 1] = np.nan
    np.savez(tmp_path / "bad.npz", waypoints=bad)
    return tmp_path


def five_paths():
    """A bundled path (inside the Panda's joint ranges), a random [-1, 1] one (joint 4 leaves its range
    [-3.07, -0.07] at the waypoints), a NaN path, one whose waypoints are all inside but whose spline leaves joint
    4's range between them, and another bundled path."""
    ex = example_paths()
    w = np.stack([ex[0], np.random.default_rng(1).uniform(-1, 1, ex[0].shape), ex[1], ex[5], ex[3]])
    w[2, 2, 2] = np.nan
    w[3, :, 3] = [-2.0, -0.5, -0.09, -0.08, -0.6, -2.0]
    return w


@pytest.fixture(scope="module")
def batch(tmp_path_factory):
    """The five paths retimed by the API and by the CLI in each format (plus the grid points as npz)."""
    d = tmp_path_factory.mktemp("batch")
    w = five_paths()
    np.savez(d / "in5.npz", waypoints=w)
    robot = jtotp.Robot.default()
    res = jtotp.retime(w, robot.limits, n_grid=N_GRID, robot=robot)
    runs = {}
    for fmt in FORMATS:
        runs[fmt] = _run(["retime", str(d / "in5.npz"), "--robot", "default", "--n-grid", str(N_GRID),
                          "--no-dense-check", "--rate", str(RATE), "--out", str(d / f"five.{fmt}")])
    runs["grid"] = _run(["retime", str(d / "in5.npz"), "--robot", "default", "--n-grid", str(N_GRID),
                         "--no-dense-check", "--out", str(d / "grid.npz")])
    return dict(dir=d, w=w, res=res, robot=robot, runs=runs,
                samples=[res[i].sample(RATE) if res[i].ok else None for i in range(len(res))])


def _run(argv):
    import contextlib
    import io

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = main(argv)
    return rc, out.getvalue(), err.getvalue()


def runs_err(batch, fmt):
    return batch["runs"][fmt][2]


def test_the_batch_is_as_intended(batch):
    res = batch["res"]
    assert [jtotp.Status(s).name for s in res.status] == ["OK", "OK", "INVALID_INPUT", "OK", "OK"]
    assert list(res.position_ok) == [True, False, True, False, True]


def read_back(fmt, path):
    """Per path, with plain readers only: index, status name, message, duration (None: failed) and samples
    {t, q, qd, qdd[, jerk], tau} (None: failed)."""
    out = []
    if fmt == "npz":
        with np.load(path) as f:
            z = {k: f[k] for k in f.files}
        for i in range(len(z["index"])):
            m = int(z["lengths"][i])
            samples = {k: z[k][i, :m] for k in ("t", "q", "qd", "qdd", "jerk", "tau")} if m else None
            assert z["status_name"][i] == jtotp.Status(int(z["status"][i])).name
            if samples is not None:  # padded with NaN after its length
                assert np.all(np.isnan(z["q"][i, m:]))
            out.append(dict(index=int(z["index"][i]), status=str(z["status_name"][i]), message=str(z["message"][i]),
                            duration=None if np.isnan(z["duration"][i]) else float(z["duration"][i]),
                            samples=samples, position_ok=bool(z["position_ok"][i]),
                            violation=str(z["position_violation"][i])))
    elif fmt == "json":
        with open(path) as f:
            doc = json.load(f)
        for e in doc["trajectories"]:
            pts = e["points"]
            samples = {"t": np.array([p["time_from_start"] for p in pts]), "q": np.array([p["positions"] for p in pts]),
                       "qd": np.array([p["velocities"] for p in pts]),
                       "qdd": np.array([p["accelerations"] for p in pts]), "jerk": np.array(e["jerk"]),
                       "tau": np.array([p["effort"] for p in pts])} if pts else None
            out.append(dict(index=e["index"], status=e["status"], message=e["message"], duration=e["duration"],
                            samples=samples, position_ok=e["position_ok"], violation=e["position_violation"]))
    else:
        with open(path, newline="") as f:
            rows = list(csv.DictReader(f))
        names = jtotp.Robot.default().joint_names
        for i in sorted({int(r["path"]) for r in rows}):
            mine = [r for r in rows if int(r["path"]) == i]
            assert len({r["status"] for r in mine}) == 1 and all(r["message"] == "" for r in mine[1:])
            failed = mine[0]["t"] == ""
            col = lambda k: np.array([[float(r[f"{k}_{n}"]) for n in names] for r in mine])
            samples = None if failed else {"t": np.array([float(r["t"]) for r in mine]), "q": col("q"), "qd": col("qd"),
                                           "qdd": col("qdd"), "jerk": col("jerk"), "tau": col("tau")}
            out.append(dict(index=i, status=mine[0]["status"], message=mine[0]["message"],
                            duration=None if failed else float(mine[-1]["t"]), samples=samples))
    return out


@pytest.mark.parametrize("fmt", FORMATS)
def test_every_format_keeps_every_path_in_its_slot(batch, fmt):
    res = batch["res"]
    rc, out, _ = batch["runs"][fmt]
    assert rc == 1, runs_err(batch, fmt)  # a failed path, and two outside the joint range
    got = read_back(fmt, batch["dir"] / f"five.{fmt}")
    assert [g["index"] for g in got] == list(range(5))
    for i, g in enumerate(got):
        assert g["status"] == jtotp.Status(int(res.status[i])).name
        assert g["message"] == res.message[i]
        if not res[i].ok:
            assert g["samples"] is None and g["duration"] is None
            continue
        ref = batch["samples"][i]
        assert g["duration"] == float(res.duration[i]) == ref.t[-1]
        for k in ("t", "q", "qd", "qdd", "jerk", "tau"):
            np.testing.assert_array_equal(g["samples"][k], getattr(ref, k), err_msg=f"path {i}, {k}")
    assert "failed" in out.splitlines()[0] and "0.0000" not in out


def test_the_summary_says_failed_in_its_slot(batch):
    rc, out, err = batch["runs"]["json"]
    res = batch["res"]
    first = out.splitlines()[0]
    times = first.split("motion time [s]: ")[1].split(";")[0].split()
    assert times == [f"{d:.4f}" if ok else "failed" for d, ok in zip(res.duration, res.ok)]
    assert first.startswith("4/5 paths OK (2 outside the joint range)")
    assert "path 2: INVALID_INPUT: waypoints contain NaN or inf" in out and err == ""


def test_grid_points_in_every_slot(batch):
    rc, out, _ = batch["runs"]["grid"]
    res = batch["res"]
    with np.load(batch["dir"] / "grid.npz") as f:
        z = {k: f[k] for k in f.files}
    assert list(z["lengths"]) == [N_GRID + 1 if ok else 0 for ok in res.ok]
    assert np.isnan(z["rate_hz"]) and "jerk" not in z
    for i in np.flatnonzero(res.ok):
        np.testing.assert_array_equal(z["q"][i], res.q[i])
        np.testing.assert_array_equal(z["t"][i], res.t[i])
        np.testing.assert_array_equal(z["tau"][i], res.tau[i])
    assert np.all(np.isnan(z["q"][2]))


def test_joint_ranges_against_a_dense_scipy_spline(batch):
    """position_ok and the worst value against scipy's CubicSpline of the same waypoints and chord knots,
    evaluated densely; then the summary and every file say it."""
    res, robot, w = batch["res"], batch["robot"], batch["w"]
    lo, hi = robot.position_lower, robot.position_upper
    for i in range(len(w)):
        if not np.all(np.isfinite(w[i])):
            assert res.position_ok[i] and res.position_violation[i] is None
            continue
        knots = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(w[i], axis=0), axis=1))])
        knots /= knots[-1]
        np.testing.assert_allclose(res.knots[i], knots, rtol=0, atol=1e-14)
        v = scipy.interpolate.CubicSpline(knots, w[i], axis=0)(np.linspace(0, 1, 200_001))
        excess = np.maximum(lo - v.min(axis=0), v.max(axis=0) - hi)
        assert res.position_ok[i] == (not np.any(excess > 1e-9)), i
        if res.position_ok[i]:
            continue
        j = int(np.argmax(excess))
        viol = res.position_violation[i]
        assert viol["joint"] == robot.joint_names[j]
        upper = v[:, j].max() - hi[j] >= lo[j] - v[:, j].min()
        dense = v[:, j].max() if upper else v[:, j].min()
        assert abs(viol["value"] - dense) < 1e-8  # and beyond the dense samples' (it is the exact extremum):
        assert (viol["value"] >= dense - 1e-14) if upper else (viol["value"] <= dense + 1e-14)
        assert viol[("upper" if upper else "lower")] == (hi[j] if upper else lo[j])
        assert viol["joints"] == [robot.joint_names[k] for k in np.flatnonzero(excess > 1e-9)]
        assert "outside the joint range" in res.message[i] and robot.joint_names[j] in res.message[i]
        assert res.status[i] == jtotp.Status.OK  # the retiming itself is valid
    assert np.all(np.all((w[3] >= lo) & (w[3] <= hi), axis=0))  # path 3: its waypoints are inside, the spline is not
    # the summary and every file
    rc, out, _ = batch["runs"]["npz"]
    for i in (1, 3):
        line = f"path {i}: OK but outside the joint range: joint {res.position_violation[i]['joint']!r} reaches"
        assert line in out
    for fmt in FORMATS:
        for i, g in enumerate(read_back(fmt, batch["dir"] / f"five.{fmt}")):
            assert ("outside the joint range" in g["message"]) == (not res.position_ok[i])
            if fmt == "json":
                assert g["position_ok"] == bool(res.position_ok[i]) and g["violation"] == res.position_violation[i]
            if fmt == "npz":
                assert g["position_ok"] == bool(res.position_ok[i])
                assert (g["violation"] != "") == (not res.position_ok[i])


@pytest.mark.parametrize("fmt", FORMATS + ("grid",))
def test_plot_reads_each_result_kind(batch, fmt, tmp_path):
    name = "grid.npz" if fmt == "grid" else f"five.{fmt}"
    png = tmp_path / f"{fmt}.png"
    rc, out, err = _run(["plot", str(batch["dir"] / name), "--index", "3", "--out", str(png)])
    assert rc == 0, err
    assert png.stat().st_size > 10_000
    rc, out, err = _run(["plot", str(batch["dir"] / name), "--index", "2"])
    assert rc == 2 and "path 2" in err and "no samples: INVALID_INPUT" in err and len(err.splitlines()) == 1


def test_plot_without_matplotlib_says_how_to_install(batch, monkeypatch):
    monkeypatch.setitem(sys.modules, "matplotlib", None)  # import matplotlib raises ImportError
    rc, out, err = _run(["plot", str(batch["dir"] / "five.npz")])
    assert rc == 2 and err.strip() == 'jtotp plot: error: jtotp plot needs matplotlib: pip install "jtotp[plot]"'


def test_plot_refuses_a_file_that_is_no_result(inputs, capsys):
    assert main(["plot", str(inputs / "paths.npz")]) == 2
    assert "not a result written by jtotp" in capsys.readouterr().err


def test_demo_writes_results_and_plots(tmp_path, capsys):
    assert main(["demo", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "16/16 OK" in out and "paths/s" in out and "warp" not in out and "HiGHS" not in out
    assert "joint ranges: 16/16 paths inside" in out
    assert all((tmp_path / f"demo_path{i}.png").stat().st_size > 10_000 for i in range(16))
    with np.load(tmp_path / "demo_result.npz") as f:
        assert list(f["index"]) == list(range(16)) and list(f["status_name"]) == ["OK"] * 16
        assert f["rate_hz"] == 1000.0 and f["free_sdot"].shape == (16, 101)
    assert main(["plot", str(tmp_path / "demo_result.npz"), "--index", "3", "--out", str(tmp_path / "p.png")]) == 0
    assert (tmp_path / "p.png").stat().st_size > 10_000


def test_json_output_reads_back_into_the_same_numbers(inputs):
    out = inputs / "one_result.json"
    assert main(["retime", str(inputs / "one.json"), "--velocity", "2", "--acceleration", "10,8", "--jerk", "100",
                 "--rate", "500", "--out", str(out), "--format", "json"]) == 0
    data = json.load(open(out))
    traj = data["trajectories"][0]
    wp = np.array(json.loads((inputs / "one.json").read_text())["waypoints"])
    ref = jtotp.retime(wp, jtotp.Limits(velocity=2.0, acceleration=np.array([10.0, 8.0]), jerk=100.0),
                       dense_check=500.0).sample(500)  # the CLI default
    assert traj["joint_names"] == ["q0", "q1"] and traj["index"] == 0 and traj["status"] == "OK"
    assert traj["position_ok"] is None  # no robot, no joint ranges
    np.testing.assert_array_equal([p["time_from_start"] for p in traj["points"]], ref.t)
    np.testing.assert_array_equal([p["positions"] for p in traj["points"]], ref.q)
    np.testing.assert_array_equal([p["velocities"] for p in traj["points"]], ref.qd)


@pytest.mark.parametrize("name,fmt,reader", [("guess.json", None, "json"), ("guess.CSV", None, "csv"),
                                             ("result.dat", "npz", "npz"), ("result.npz", "npz", "npz")])
def test_out_suffix_gives_the_format(inputs, capsys, name, fmt, reader):
    out = inputs / name
    argv = ["retime", str(inputs / "one.json"), "--velocity", "2", "--no-dense-check", "--n-grid", "20",
            "--out", str(out)] + (["--format", fmt] if fmt else [])
    assert main(argv) == 0
    assert f"written to {out} ({reader})" in capsys.readouterr().out
    assert sorted(p.name for p in inputs.iterdir() if p.name.startswith(out.stem)) == [name]  # nothing appended
    if reader == "json":
        assert json.load(open(out))["trajectories"][0]["status"] == "OK"
    elif reader == "csv":
        assert next(csv.reader(open(out)))[:4] == ["path", "status", "message", "t"]
    else:
        assert list(np.load(out)["status_name"]) == ["OK"]


@pytest.mark.parametrize("name,fmt,words", [("guess.txt", None, "cannot tell the format"),
                                            ("guess", None, "cannot tell the format"),
                                            ("guess.json", "csv", "ends in .json but --format is csv")])
def test_out_suffix_refused(inputs, capsys, name, fmt, words):
    argv = ["retime", str(inputs / "one.json"), "--velocity", "2", "--out", str(inputs / name)]
    assert main(argv + (["--format", fmt] if fmt else [])) == 2
    err = capsys.readouterr().err
    assert words in err and len(err.splitlines()) == 1
    assert not any(p.name.startswith("guess") for p in inputs.iterdir())


def test_zero_length_path_summary_has_no_nan(inputs, capsys):
    w = np.random.default_rng(3).uniform(-1, 1, (2, 4, 2))
    w[1] = 0.5
    np.savez(inputs / "still.npz", waypoints=w)
    assert main(["retime", str(inputs / "still.npz"), "--velocity", "1", "--rate", "200", "--n-grid", "20",
                 "--out", str(inputs / "r.csv")]) == 0
    out = capsys.readouterr().out
    assert "nan" not in out.lower() and "worst value/limit" in out
    np.savez(inputs / "still1.npz", waypoints=w[1:])
    assert main(["retime", str(inputs / "still1.npz"), "--velocity", "1", "--n-grid", "20",
                 "--out", str(inputs / "r.csv")]) == 0
    out = capsys.readouterr().out
    assert "nan" not in out.lower() and "no path to check" in out


def test_failed_paths_exit_1_and_are_listed(inputs, capsys):
    assert main(["retime", str(inputs / "bad.npz"), "--velocity", "1", "--out", str(inputs / "r.npz")]) == 1
    assert "path 1: INVALID_INPUT" in capsys.readouterr().out


def test_start_and_end_speed_along_the_tangent(inputs, capsys):
    """--start-speed / --end-speed: joint speed |qd| along the path's tangent (scipy's spline), as the API's
    start_velocity / end_velocity give; with jerk limits (the ramps from the moving states)."""
    w = np.load(inputs / "paths.npz")["waypoints"]
    args = ["retime", str(inputs / "paths.npz"), "--velocity", "2", "--acceleration", "10", "--jerk", "200",
            "--no-dense-check", "--out", str(inputs / "moving.npz")]
    assert main(args + ["--start-speed", "0.4", "--end-speed", "0.2"]) == 0, capsys.readouterr()
    out = np.load(inputs / "moving.npz")
    s = np.array([0.0, 1.0])
    tangents = np.stack([spline_derivatives(p, s)[1] for p in w])  # (B, 2, dof)
    unit = tangents / np.linalg.norm(tangents, axis=2, keepdims=True)
    res = jtotp.retime(w, jtotp.Limits(velocity=2.0, acceleration=10.0, jerk=200.0),
                       start_velocity=0.4 * unit[:, 0], end_velocity=0.2 * unit[:, 1])
    assert np.all(res.ok), res.message
    np.testing.assert_allclose(out["duration"], res.duration, rtol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(res.qd[:, [0, -1]], axis=2), [[0.4, 0.2]] * len(w), rtol=1e-9)
    rest = jtotp.retime(w, jtotp.Limits(velocity=2.0, acceleration=10.0, jerk=200.0))
    assert np.all(res.duration < rest.duration)
    assert main(args + ["--start-speed", "-1"]) == 2
    assert "--start-speed: expected a speed >= 0" in capsys.readouterr().err


def test_start_and_end_acceleration_as_the_api_takes_them(inputs, capsys):
    """--start-acceleration / --end-acceleration: joint accelerations at the ends, as `retime`'s
    start_acceleration / end_acceleration give: from rest along the tangent (scipy's spline), and at a moving end
    the curvature's part q'' sdot^2 plus one along q'; one that leaves the path is exit 2 with retime's message."""
    w = np.load(inputs / "paths.npz")["waypoints"][0]
    np.savez(inputs / "one.npz", waypoints=w)
    _, d1, d2 = spline_derivatives(w, np.array([0.0, 1.0]))
    unit = d1 / np.linalg.norm(d1, axis=1, keepdims=True)
    speed = 0.3  # the end's joint speed |qd|: sdot = speed / |q'|
    x_end = (speed / np.linalg.norm(d1[1])) ** 2
    start, end = 2.0 * unit[0], d2[1] * x_end - 0.2 * d1[1]  # from rest forward; the end decelerating
    limits = jtotp.Limits(velocity=2.0, acceleration=10.0, jerk=20.0)  # the ramps bind at this jerk
    args = ["retime", str(inputs / "one.npz"), "--velocity", "2", "--acceleration", "10", "--jerk", "20",
            "--no-dense-check", "--end-speed", str(speed), "--out", str(inputs / "accel.npz")]
    flag = lambda v: ",".join(repr(float(a)) for a in v)
    # with "=": a list that starts with a minus sign is a value, not an option
    assert main(args + [f"--start-acceleration={flag(start)}", f"--end-acceleration={flag(end)}"]) == 0, \
        capsys.readouterr()
    res = jtotp.retime(w, limits, end_speed=speed, start_acceleration=start, end_acceleration=end)
    assert res.ok, res.message
    out = np.load(inputs / "accel.npz")
    np.testing.assert_allclose(out["duration"], res.duration, rtol=1e-9)
    np.testing.assert_allclose(res.end_sddot, [2.0 / np.linalg.norm(d1[0]), -0.2], rtol=1e-9)  # taken as given
    assert res.duration < jtotp.retime(w, limits, end_speed=speed).duration - 1e-3  # the head start shows
    off = np.roll(unit[0], 1) - (np.roll(unit[0], 1) @ unit[0]) * unit[0]  # across the tangent: off the path
    assert main(args + [f"--start-acceleration={flag(off)}"]) == 2
    assert "start_acceleration of path 0 is not an acceleration along the path" in capsys.readouterr().err
    assert main(args + ["--start-acceleration", "1,x"]) == 2
    assert "--start-acceleration: expected joint accelerations" in capsys.readouterr().err


def _write_inputs(d):
    (d / "ragged.json").write_text(json.dumps({"waypoints": [[[0, 0], [1, 1]], [[0, 0], [1, 1], [2, 2]]]}))
    (d / "short.json").write_text(json.dumps({"waypoints": [[0, 0, 0], [1, 1]]}))
    (d / "text.json").write_text(json.dumps({"waypoints": [[0, 0], [1, "a"]]}))
    (d / "null.json").write_text(json.dumps({"waypoints": [[0, 0], [1, None]]}))
    (d / "nokey.json").write_text(json.dumps({"paths": [[0, 0], [1, 1]]}))
    (d / "broken.json").write_text("{waypoints: ")
    np.savez(d / "empty.npz", waypoints=np.zeros((0, 5, 7)))
    (d / "empty.json").write_text(json.dumps({"waypoints": []}))
    np.savez(d / "strings.npz", waypoints=np.array([["a", "b"], ["c", "d"]]))
    (d / "robot.xml").write_text("<html><body>not a robot</body></html>")
    (d / "robot.urdf").write_bytes(b"\x00\x01binary")


@pytest.mark.parametrize("args,words", [
    (["retime", "missing.npz", "--velocity", "1", "--out", "x.npz"], "not found"),
    (["retime", "{paths}", "--velocity", "-1", "--out", "x.npz"], "positive"),
    (["retime", "{paths}", "--velocity", "1,2", "--out", "x.npz"], "shape"),
    (["retime", "{paths}", "--velocity", "abc", "--out", "x.npz"], "number"),
    (["retime", "{paths}", "--out", "x.npz"], "at least one"),
    (["retime", "{paths}", "--velocity", "1", "--torque", "5", "--out", "x.npz"], "need a robot"),
    (["retime", "{paths}", "--velocity", "1", "--robot", "missing.xml", "--out", "x.npz"], "not found"),
    (["retime", "{paths}", "--velocity", "1", "--n-grid", "1", "--out", "x.npz"], "n_grid"),
    (["retime", "empty.npz", "--velocity", "1", "--out", "x.npz"], "empty.npz: the batch is empty"),
    (["retime", "empty.json", "--velocity", "1", "--out", "x.npz"], "empty.json: the batch is empty"),
    (["retime", "ragged.json", "--velocity", "1", "--out", "x.npz"],
     "ragged.json: 'waypoints' is ragged: waypoints[1] is a list of shape (3, 2) but waypoints[0] is a list of "
     "shape (2, 2)"),
    (["retime", "short.json", "--velocity", "1", "--out", "x.npz"], "short.json: 'waypoints' is ragged: waypoints[1]"),
    (["retime", "text.json", "--velocity", "1", "--out", "x.npz"], 'text.json: waypoints[1][1] is "a", not a number'),
    (["retime", "null.json", "--velocity", "1", "--out", "x.npz"], "null.json: waypoints[1][1] is null, not a number"),
    (["retime", "nokey.json", "--velocity", "1", "--out", "x.npz"], 'nokey.json: expected an object {"waypoints"'),
    (["retime", "broken.json", "--velocity", "1", "--out", "x.npz"], "broken.json: not valid JSON"),
    (["retime", "strings.npz", "--velocity", "1", "--out", "x.npz"], "strings.npz: 'waypoints' holds <U1 values"),
    (["retime", "{paths}", "--velocity", "1", "--robot", "robot.xml", "--out", "x.npz"],
     "robot.xml: not an MJCF or URDF model (its root element is <html>"),
    (["retime", "{paths}", "--velocity", "1", "--robot", "robot.urdf", "--out", "x.npz"],
     "robot.urdf: not an MJCF or URDF model (not XML"),
    (["retime", "{paths}", "--velocity", "1", "--robot", "{paths}", "--out", "x.npz"],
     "paths.npz: not an MJCF or URDF model"),
    (["retime", "{paths}", "--velocity", "1", "--out", "{paths}"], "--out is the input file"),
    (["plot", "missing.npz"], "not found"),
])
def test_bad_input_exits_2_with_one_line(inputs, capsys, args, words):
    _write_inputs(inputs)
    args = [a.replace("{paths}", str(inputs / "paths.npz")) for a in args]
    args = [str(inputs / a) if a.endswith((".npz", ".xml", ".json", ".urdf")) and "/" not in a else a for a in args]
    assert main(args) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and words in err and "Traceback" not in err, err


def test_no_traceback_in_a_real_process(inputs):
    p = subprocess.run([sys.executable, "-m", "jtotp", "retime", str(inputs / "paths.npz"), "--velocity", "-1",
                        "--out", str(inputs / "x.npz")], capture_output=True, text=True)
    assert p.returncode == 2 and "Traceback" not in p.stderr and p.stdout == ""


def test_help_has_examples_and_explains_format_and_index(capsys):
    for cmd in ("demo", "retime", "plot"):
        with pytest.raises(SystemExit):
            main([cmd, "--help"])
        text = capsys.readouterr().out
        assert "xample" in text
        if cmd == "retime":
            assert "default: from the suffix of --out" in " ".join(text.split())
        if cmd == "plot":
            assert "its index in the input batch" in " ".join(text.split())


def test_write_result_with_per_path_limits_and_plot(tmp_path):
    from jtotp import trajectory

    w = np.random.default_rng(0).uniform(-1, 1, (3, 4, 2))
    lim = jtotp.Limits(velocity=np.array([[1, 2], [2, 3], [3, 4.0]]), acceleration=(-5.0, np.array([6, np.inf])))
    res = jtotp.retime(w, lim, n_grid=20)
    for fmt in FORMATS:
        trajectory.write_result(res, str(tmp_path / f"pp.{fmt}"), fmt, rate_hz=100)
        assert main(["plot", str(tmp_path / f"pp.{fmt}"), "--index", "1", "--out", str(tmp_path / f"{fmt}.png")]) == 0
    doc = json.load(open(tmp_path / "pp.json"))
    assert doc["limits"]["velocity"]["upper"][1] == [2.0, 3.0]
    assert doc["limits"]["acceleration"]["upper"][0] == [6.0, None]
    with np.load(tmp_path / "pp.npz") as f:
        np.testing.assert_array_equal(f["upper_velocity"], lim.velocity)
        assert "position_ok" not in f.files  # no robot: no joint ranges
    trajectory.write(res[0].sample(100), str(tmp_path / "one.json"), "json")  # a Trajectory alone, as before
    assert json.load(open(tmp_path / "one.json"))["trajectories"][0]["index"] == 0
