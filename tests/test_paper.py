"""The paper's evaluation script, reduced (one motion, N = 25 and 100), so that it cannot rot."""

import json
import pathlib
import subprocess
import sys

SCRIPT = pathlib.Path(__file__).parents[1] / "benchmarks" / "paper.py"


def test_paper_quick_run_writes_tables_and_plots(tmp_path):
    p = subprocess.run([sys.executable, str(SCRIPT), "--quick", "--out", str(tmp_path)], capture_output=True,
                       text=True, timeout=600)
    assert p.returncode == 0, p.stderr[-2000:]
    data = json.loads((tmp_path / "paper.json").read_text())
    for row in data["motion_times"]:
        # a jerk limit never makes the motion faster; the ramps from and to rest cost time
        assert row["jerk 100, ramps on"] >= row["jerk 1000, ramps on"] * (1 - 1e-9) >= row["free"] * (1 - 1e-9)
        assert row["jerk 100, ramps on"] >= row["jerk 100, ramps off"] * (1 - 1e-9)
    for row in data["baselines"]:
        # the one-shot baselines are feasible for the same rows, so never faster than the converged SLP
        assert row["pseudo"] >= row["slp"] * (1 - 1e-9) and row["tangent"] >= row["slp"] * (1 - 1e-9)
    by_jerk = {r["jerk"]: r for r in data["tracking"]}
    assert max(by_jerk[100.0]["peak_torque_rate"]) < max(by_jerk[None]["peak_torque_rate"])
    assert max(by_jerk[None]["max_error"]) < 0.05  # the controller tracks (rad)
    for name in ("paper.md", "paper_phase_plane.png", "paper_tracking.png"):
        assert (tmp_path / name).stat().st_size > 1000
