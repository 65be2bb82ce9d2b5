"""The paper's evaluation on the bundled Panda: what jerk limits cost, the one-shot baselines, simulated tracking.

1. Motion time with jerk limits 100 and 1000 rad/s^3 against none, with boundary_jerk on and off, for N = 25, 100
   and 400 (velocity, acceleration and torque limits from the data sheet; no torque-rate limit, as in the paper).
2. The pseudo-jerk baseline (h held at its value on the jerk-free profile x0, with x <= x0) and a single
   tangent-plane linearisation at x0, each solved to optimality once, against the converged SLP; phase planes.
3. Tracking in MuJoCo at 1 kHz: the plant carries an unmodelled 1 kg box at the hand, the controller is
   tau = tau_ff(t) + Kp (q_d - q) + Kd (qd_d - qd) with the feed-forward from the nominal model (gravity
   included) plus the rotor inertia ARMATURE * qdd_d (the plant has it on every joint, as real drives do),
   applied one 1 ms step late, held for 1 ms (physics at 10 kHz) and clipped to the torque limits;
   gains Kp = KP, Kd = KD below (Franka's example joint-impedance gains). Per
   joint: RMS torque, peak mechanical power max |tau qdot| [W], peak torque rate [N m/s], RMS / max tracking error.

Run: python benchmarks/paper.py [--quick]    (--quick: one motion, N = 25 and 100 only; used by the tests)
Writes benchmarks/results/paper.json, paper.md and paper_*.png (or into --out).
"""

import argparse
import functools
import importlib.resources
import json
import pathlib
import time

import numpy as np

import jtotp

HERE = pathlib.Path(__file__).parent
KP = np.array([600.0, 600.0, 600.0, 600.0, 250.0, 150.0, 50.0])
KD = np.array([50.0, 50.0, 50.0, 50.0, 30.0, 25.0, 15.0])
PAYLOAD_KG = 1.0
SUBSTEPS = 10  # physics at 10 kHz under the 1 kHz controller
ARMATURE = 0.1  # reflected rotor inertia [kg m^2] per joint, in the plant and in the feed-forward
JERKS = (None, 1000.0, 100.0)


def motions(quick):
    data = json.loads((HERE / "data" / "box_motions.json").read_text())["motions"]
    items = {k: np.array(v) for k, v in data.items()}
    return dict(list(items.items())[:1]) if quick else items


def label(j):
    return "no jerk limit" if j is None else f"jerk {j:g}"


def motion_times(robot, paths, grids):
    base = robot.limits.replace(torque_rate=None)
    rows = []
    for name, wp in paths.items():
        for n in grids:
            free = jtotp.retime(wp, base.replace(jerk=None), n_grid=n, robot=robot)
            row = dict(motion=name, n_grid=n, free=float(free.duration))
            for j in JERKS[1:]:
                for bj in (True, False):
                    r = jtotp.retime(wp, base.replace(jerk=j), n_grid=n, robot=robot, boundary_jerk=bj)
                    row[f"jerk {j:g}, ramps {'on' if bj else 'off'}"] = float(r.duration) if r.ok else None
            rows.append(row)
    return rows


def baselines(robot, paths, n):
    base = robot.limits.replace(torque_rate=None)
    rows, profiles = [], {}
    for name, wp in paths.items():
        free = jtotp.retime(wp, base.replace(jerk=None), n_grid=n, robot=robot)
        for j in JERKS[1:]:
            row = dict(motion=name, jerk=j, free=float(free.duration))
            for method in ("slp", "tangent", "pseudo"):
                r = jtotp.retime(wp, base.replace(jerk=j), n_grid=n, robot=robot, third_order=method)
                row[method] = float(r.duration) if r.ok else None
                profiles[(name, j, method)] = r
            rows.append(row)
        profiles[(name, None, "free")] = free
    return rows, profiles


def simulate(robot, traj):
    """Runs the trajectory on the plant (model + payload); returns the applied torques and the actual states."""
    import mujoco

    model = _plant()
    data = mujoco.MjData(model)
    qi, vi = robot.qpos_index, robot.dof_index
    data.qpos[qi], data.qvel[vi] = traj.q[0], 0.0
    lo, hi = -np.asarray(robot.limits.torque), np.asarray(robot.limits.torque)
    m = len(traj.t)
    tau, q, qd = np.zeros((m, 7)), np.zeros((m, 7)), np.zeros((m, 7))
    for i in range(m):
        q[i], qd[i] = data.qpos[qi], data.qvel[vi]
        k = max(i - 1, 0)  # one step of latency
        ff = traj.tau[k] + ARMATURE * traj.qdd[k]
        tau[i] = np.clip(ff + KP * (traj.q[i] - q[i]) + KD * (traj.qd[i] - qd[i]), lo, hi)
        data.qfrc_applied[vi] = tau[i]
        mujoco.mj_step(model, data, nstep=SUBSTEPS)  # zero-order hold of the 1 kHz command
    return tau, q, qd


@functools.lru_cache(maxsize=1)
def _plant():
    """The bundled model with rotor inertia (ARMATURE) and an unmodelled box (PAYLOAD_KG, 10 cm cube) held
    16 cm beyond the hand."""
    import mujoco

    spec = mujoco.MjSpec.from_file(str(importlib.resources.files("jtotp").joinpath("data/panda.xml")))
    for joint in spec.joints:
        joint.armature = ARMATURE
    hand = spec.body("hand")
    box = hand.add_body(name="payload", pos=[0, 0, 0.16])
    box.add_geom(type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.05, 0.05, 0.05], mass=PAYLOAD_KG, contype=0, conaffinity=0)
    model = spec.compile()
    model.opt.timestep = 1.0 / (1000.0 * SUBSTEPS)
    return model


def tracking_metrics(traj, tau, q, qd):
    dt = np.diff(traj.t)[:, None]
    err = traj.q - q
    return dict(rms_torque=np.sqrt(np.mean(tau**2, axis=0)), peak_power=np.max(np.abs(tau * qd), axis=0),
                peak_torque_rate=np.max(np.abs(np.diff(tau, axis=0)) / dt, axis=0),
                rms_error=np.sqrt(np.mean(err**2, axis=0)), max_error=np.max(np.abs(err), axis=0))


def tracking(robot, paths, n):
    base = robot.limits.replace(torque_rate=None)
    out, runs = {}, {}
    for name, wp in paths.items():
        for j in JERKS:
            r = jtotp.retime(wp, base.replace(jerk=j), n_grid=n, robot=robot)
            traj = r.sample(1000.0)
            tau, q, qd = simulate(robot, traj)
            out[(name, j)] = {k: v.tolist() for k, v in tracking_metrics(traj, tau, q, qd).items()}
            out[(name, j)]["duration"] = float(r.duration)
            runs[(name, j)] = (traj, q, qd)
    return out, runs


def plots(out, profiles, runs, phase_motion, motion):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 2, figsize=(11, 3.6))
    for a, j in zip(ax, JERKS[1:]):
        free = profiles[(phase_motion, None, "free")]
        a.plot(free.s, free.sdot, "k--", lw=1, label="no jerk limit")
        for method, style in (("slp", "C0-"), ("tangent", "C1-."), ("pseudo", "C2:")):
            r = profiles[(phase_motion, j, method)]
            a.plot(r.s, r.sdot, style, label=f"{method}: T = {float(r.duration):.4f} s")
        a.set(xlabel="s", ylabel="sdot [1/s]", title=f"{phase_motion}, jerk {j:g} rad/s^3")
        a.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "paper_phase_plane.png", dpi=110)
    fig, ax = plt.subplots(2, 2, figsize=(11, 6), sharex="col")
    for col, j in enumerate((None, 100.0)):
        traj, q, qd = runs[(motion, j)]
        for jn in range(7):
            ax[0, col].plot(traj.t, traj.q[:, jn], color=f"C{jn}", lw=1)
            ax[0, col].plot(traj.t, q[:, jn], color=f"C{jn}", ls=":", lw=1.5)
            ax[1, col].plot(traj.t, traj.qd[:, jn], color=f"C{jn}", lw=1)
            ax[1, col].plot(traj.t, qd[:, jn], color=f"C{jn}", ls=":", lw=1.5)
        ax[0, col].set(ylabel="q [rad]", title=f"{motion}, {label(j)}: desired (solid), actual (dotted)")
        ax[1, col].set(xlabel="t [s]", ylabel="qd [rad/s]")
    fig.tight_layout()
    fig.savefig(out / "paper_tracking.png", dpi=110)


def markdown(times, base_rows, track, motion):
    lines = ["# The paper's evaluation on the bundled Panda", "",
             "## Motion time [s] and the cost of jerk limits (ramps = boundary_jerk)", "",
             "| motion | N | no jerk | jerk 1000 | +% | jerk 1000, no ramps | jerk 100 | +% | jerk 100, no ramps |",
             "|---|---|---|---|---|---|---|---|---|"]
    pct = lambda a, b: f"{100 * (a / b - 1):.2f}" if a else "-"
    fmt = lambda v: f"{v:.4f}" if v else "failed"
    for r in times:
        j1, j2 = r["jerk 1000, ramps on"], r["jerk 100, ramps on"]
        lines.append(f"| {r['motion']} | {r['n_grid']} | {r['free']:.4f} | {fmt(j1)} | {pct(j1, r['free'])} | "
                     f"{fmt(r['jerk 1000, ramps off'])} | {fmt(j2)} | {pct(j2, r['free'])} | "
                     f"{fmt(r['jerk 100, ramps off'])} |")
    lines += ["", "## One-shot baselines against the converged SLP (N = 100): motion time [s], % slower than SLP", "",
              "| motion | jerk | no jerk | SLP | tangent at x0 | +% | pseudo-jerk | +% |", "|---|---|---|---|---|---|---|---|"]
    for r in base_rows:
        lines.append(f"| {r['motion']} | {r['jerk']:g} | {r['free']:.4f} | {fmt(r['slp'])} | {fmt(r['tangent'])} | "
                     f"{pct(r['tangent'], r['slp'])} | {fmt(r['pseudo'])} | {pct(r['pseudo'], r['slp'])} |")
    lines += ["", f"## Tracking in simulation, motion {motion} (Table I-like), per joint", "",
              f"Plant: bundled model + unmodelled {PAYLOAD_KG:g} kg box; PD + feed-forward (1 ms late), Kp = "
              f"{KP.tolist()}, Kd = {KD.tolist()}. Power is max |tau qdot| in W (not the paper's Nm^2/s).", "",
              "| joint | " + " | ".join(f"{m} ({label(j)})" for m in ("RMS tau [Nm]", "peak power [W]",
                                                                      "peak dtau/dt [Nm/s]", "RMS err [mrad]")
                                     for j in JERKS) + " |",
              "|---|" + "---|" * (4 * len(JERKS))]
    for jn in range(7):
        cells = []
        for key, scale in (("rms_torque", 1), ("peak_power", 1), ("peak_torque_rate", 1), ("rms_error", 1e3)):
            cells += [f"{track[(motion, j)][key][jn] * scale:.3g}" for j in JERKS]
        lines.append(f"| {jn + 1} | " + " | ".join(cells) + " |")
    lines += ["", "## Tracking summary over all motions (worst joint)", "",
              "| motion | limit | T [s] | max RMS tau | max peak power | max peak dtau/dt | max RMS err [mrad] | max err [mrad] |",
              "|---|---|---|---|---|---|---|---|"]
    for (name, j), m in track.items():
        lines.append(f"| {name} | {label(j)} | {m['duration']:.4f} | {max(m['rms_torque']):.3g} | "
                     f"{max(m['peak_power']):.3g} | {max(m['peak_torque_rate']):.4g} | "
                     f"{1e3 * max(m['rms_error']):.3g} | {1e3 * max(m['max_error']):.3g} |")
    return "\n".join(lines) + "\n"


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="one motion, N = 25 and 100 (the test's run)")
    ap.add_argument("--out", default=str(HERE / "results"))
    args = ap.parse_args(argv)
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    robot = jtotp.Robot.default()
    paths = motions(args.quick)
    times = motion_times(robot, paths, (25, 100) if args.quick else (25, 100, 400))
    base_rows, profiles = baselines(robot, paths, 100)
    track, runs = tracking(robot, paths, 100)
    motion = next(iter(paths))
    worst = max((r for r in base_rows if r["pseudo"] and r["slp"]), key=lambda r: r["pseudo"] / r["slp"])
    plots(out, profiles, runs, worst["motion"], motion)  # phase planes where the baselines differ most
    md = markdown(times, base_rows, track, motion)
    (out / "paper.md").write_text(md)
    (out / "paper.json").write_text(json.dumps(dict(
        motion_times=times, baselines=base_rows,
        tracking=[dict(motion=k[0], jerk=k[1], **v) for k, v in track.items()],
        seconds=time.perf_counter() - t0), indent=1))
    print(md)
    print(f"written to {out} in {time.perf_counter() - t0:.1f} s")


if __name__ == "__main__":
    main()
