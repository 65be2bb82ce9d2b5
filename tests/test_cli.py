"""The command line end to end in a temporary folder: demo, retime (each format), plot, exit codes."""

import json
import subprocess
import sys

import numpy as np
import pytest

from jtotp.cli import main


@pytest.fixture
def inputs(tmp_path):
    rng = np.random.default_rng(0)
    np.savez(tmp_path / "paths.npz", waypoints=rng.uniform(-1, 1, (3, 5, 7)))
    (tmp_path / "one.json").write_text(json.dumps({"waypoints": rng.uniform(-1, 1, (4, 2)).tolist()}))
    bad = rng.uniform(-1, 1, (2, 4, 2))
    bad[1, 1, 1] = np.nan
    np.savez(tmp_path / "bad.npz", waypoints=bad)
    return tmp_path


def test_demo_writes_results_and_plot_reads_them(tmp_path, capsys):
    assert main(["demo", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "16/16 OK" in out and "paths/s" in out and "warp" not in out and "HiGHS" not in out
    assert main(["plot", str(tmp_path / "demo_result.npz"), "--index", "3", "--out", str(tmp_path / "p.png")]) == 0
    assert (tmp_path / "p.png").stat().st_size > 10_000


@pytest.mark.parametrize("fmt", ["npz", "json", "csv"])
def test_retime_each_format(inputs, fmt):
    out = inputs / f"result.{fmt}"
    assert main(["retime", str(inputs / "paths.npz"), "--robot", "default", "--jerk", "500", "--rate", "1000",
                 "--out", str(out), "--format", fmt]) == 0
    assert out.stat().st_size > 0


def test_json_output_reads_back_into_the_same_numbers(inputs):
    import jtotp

    out = inputs / "one_result.json"
    assert main(["retime", str(inputs / "one.json"), "--velocity", "2", "--acceleration", "10,8", "--jerk", "100",
                 "--rate", "500", "--out", str(out), "--format", "json"]) == 0
    data = json.load(open(out))
    traj = data["trajectories"][0]
    wp = np.array(json.loads((inputs / "one.json").read_text())["waypoints"])
    ref = jtotp.retime(wp, jtotp.Limits(velocity=2.0, acceleration=np.array([10.0, 8.0]), jerk=100.0),
                       dense_check=500.0).sample(500)  # the CLI default
    assert traj["joint_names"] == ["q0", "q1"]
    np.testing.assert_array_equal([p["time_from_start"] for p in traj["points"]], ref.t)
    np.testing.assert_array_equal([p["positions"] for p in traj["points"]], ref.q)
    np.testing.assert_array_equal([p["velocities"] for p in traj["points"]], ref.qd)


def test_failed_paths_exit_1_and_are_listed(inputs, capsys):
    assert main(["retime", str(inputs / "bad.npz"), "--velocity", "1", "--out", str(inputs / "r.npz")]) == 1
    assert "path 1: INVALID_INPUT" in capsys.readouterr().out


@pytest.mark.parametrize("args,words", [
    (["retime", "missing.npz", "--velocity", "1", "--out", "x.npz"], "not found"),
    (["retime", "{paths}", "--velocity", "-1", "--out", "x.npz"], "positive"),
    (["retime", "{paths}", "--velocity", "1,2", "--out", "x.npz"], "shape"),
    (["retime", "{paths}", "--velocity", "abc", "--out", "x.npz"], "number"),
    (["retime", "{paths}", "--out", "x.npz"], "at least one"),
    (["retime", "{paths}", "--velocity", "1", "--torque", "5", "--out", "x.npz"], "need a robot"),
    (["retime", "{paths}", "--velocity", "1", "--robot", "missing.xml", "--out", "x.npz"], "not found"),
    (["retime", "{paths}", "--velocity", "1", "--n-grid", "1", "--out", "x.npz"], "n_grid"),
    (["plot", "missing.npz"], "not found"),
])
def test_bad_input_exits_2_with_one_line(inputs, capsys, args, words):
    args = [a.replace("{paths}", str(inputs / "paths.npz")) for a in args]
    args = [str(inputs / a) if a.endswith((".npz", ".xml")) and "/" not in a else a for a in args]
    assert main(args) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and words in err and "Traceback" not in err


def test_no_traceback_in_a_real_process(inputs):
    p = subprocess.run([sys.executable, "-m", "jtotp", "retime", str(inputs / "paths.npz"), "--velocity", "-1",
                        "--out", str(inputs / "x.npz")], capture_output=True, text=True)
    assert p.returncode == 2 and "Traceback" not in p.stderr and p.stdout == ""


def test_help_has_examples(capsys):
    for cmd in ("demo", "retime", "plot"):
        with pytest.raises(SystemExit):
            main([cmd, "--help"])
        assert "xample" in capsys.readouterr().out
