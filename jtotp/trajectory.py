"""Executable trajectories: control-rate samples along the geometric path, a dense limit check, exports.

s(t) between grid points is a quintic Hermite in time on each segment: it matches s and sdot at both nodes and
sddot = the mean of the two one-sided values u_{k-1}, u_k at interior nodes (zero at both ends, so the motion
starts and stops with zero acceleration). s(t) is then C2, and joint jerk q''' sdot^3 + 3 q'' sdot sddot +
q' sdddot is finite everywhere, including the ramps from and to rest. q = path(s(t)) stays on the spline.
"""

from __future__ import annotations

import csv
import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np

from . import path as path_mod
from .limits import normalise


@dataclasses.dataclass(frozen=True)
class Trajectory:
    """Samples on a uniform time grid (M,): s, sdot, sddot and q, qd, qdd, jerk (M, dof) (sddot and jerk are
    None for the grid points themselves, whose sddot is two-valued); tau (M, dof) with a robot; torque_rate (M-1, dof) by differences of tau. position_ok: None without a robot's joint range, else
    whether every sample lies inside it (the spline may overshoot between waypoints)."""

    t: np.ndarray
    s: np.ndarray
    sdot: np.ndarray
    sddot: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    jerk: np.ndarray
    tau: np.ndarray | None
    torque_rate: np.ndarray | None
    joint_names: tuple
    position_ok: bool | None


def _quintic(h, s0, v0, a0, s1, v1, a1):
    ds = s1 - s0
    c3 = (20 * ds - (8 * v1 + 12 * v0) * h - (3 * a0 - a1) * h**2) / (2 * h**3)
    c4 = (-30 * ds + (14 * v1 + 16 * v0) * h + (3 * a0 - 2 * a1) * h**2) / (2 * h**4)
    c5 = (12 * ds - 6 * (v1 + v0) * h - (a0 - a1) * h**2) / (2 * h**5)
    return c3, c4, c5


def time_law(res, t):
    """s, sdot, sddot, sdddot at the times t (M,) of a single-path result."""
    s, sdot, nodes_t = res.s, res.sdot, res.t
    delta = np.diff(s)
    u = np.diff(res.x) / (2 * delta)
    acc = np.concatenate([[0.0], 0.5 * (u[:-1] + u[1:]), [0.0]])
    h = np.diff(nodes_t)
    k = np.clip(np.searchsorted(nodes_t, t, side="right") - 1, 0, len(h) - 1)
    tau = np.clip(t - nodes_t[k], 0.0, h[k])
    c3, c4, c5 = _quintic(h[k], s[k], sdot[k], acc[k], s[k + 1], sdot[k + 1], acc[k + 1])
    pos = s[k] + sdot[k] * tau + acc[k] / 2 * tau**2 + c3 * tau**3 + c4 * tau**4 + c5 * tau**5
    vel = sdot[k] + acc[k] * tau + 3 * c3 * tau**2 + 4 * c4 * tau**3 + 5 * c5 * tau**4
    accel = acc[k] + 6 * c3 * tau + 12 * c4 * tau**2 + 20 * c5 * tau**3
    jerk = 6 * c3 + 24 * c4 * tau + 60 * c5 * tau**2
    return np.clip(pos, 0.0, 1.0), np.maximum(vel, 0.0), accel, jerk


def sample(res, rate_hz: float = 1000.0) -> Trajectory:
    """Samples a single-path result at `rate_hz` (the last sample is at exactly t = T)."""
    if res.batched:
        raise ValueError("sample: index the batch first (res[i].sample(...)) or use sample_batch")
    if res.knots is None:
        raise ValueError("sample needs the spline: it is available for paths given as waypoints, not SampledPath")
    if not rate_hz > 0:
        raise ValueError(f"rate_hz must be positive, got {rate_hz!r}")
    T = float(res.duration)
    t = np.append(np.arange(0.0, T, 1.0 / rate_hz), T) if T > 0 else np.zeros(1)
    s, sd, sdd, sddd = time_law(res, t) if T > 0 else (np.zeros(1),) * 4
    with jax.enable_x64(True):
        p = path_mod.evaluate_spline(jnp.asarray(res.knots), jnp.asarray(res.coeffs), jnp.asarray(s))
        q, d1, d2, d3 = (np.asarray(a) for a in (p.q, p.dq, p.ddq, p.dddq))
    col = lambda a: a[:, None]
    qd = d1 * col(sd)
    qdd = d2 * col(sd**2) + d1 * col(sdd)
    jerk = d3 * col(sd**3) + 3 * d2 * col(sd * sdd) + d1 * col(sddd)
    tau = rate = position_ok = None
    names = tuple(f"q{j}" for j in range(q.shape[1]))
    if res.robot is not None:
        m, c, g = res.robot.coefficients(q, d1, d2)
        tau = m * col(sdd) + c * col(sd**2) + g
        rate = np.diff(tau, axis=0) / col(np.diff(t)) if len(t) > 1 else np.zeros((0, q.shape[1]))
        names = res.robot.joint_names
        position_ok = bool(np.all(q >= res.robot.position_lower - 1e-12) and np.all(q <= res.robot.position_upper + 1e-12))
    return Trajectory(t=t, s=s, sdot=sd, sddot=sdd, q=q, qd=qd, qdd=qdd, jerk=jerk, tau=tau, torque_rate=rate,
                      joint_names=names, position_ok=position_ok)


def check(res, rate_hz: float = 1000.0) -> dict:
    """For each limited kind, {'ratio': worst value / limit over the dense samples, 't': when, 'joint': which}."""
    traj = sample(res, rate_hz)
    bounds = normalise(res.limits, traj.q.shape[1])
    values = {"velocity": traj.qd, "acceleration": traj.qdd, "jerk": traj.jerk, "torque": traj.tau,
              "torque_rate": traj.torque_rate}
    out = {}
    for kind, v in values.items():
        if v is None or not bounds.has(kind) or not len(v):
            continue
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = np.where(v >= 0, v / bounds.upper[kind], v / bounds.lower[kind])
        ratio = np.where(np.isfinite(ratio), ratio, 0.0)
        i, j = np.unravel_index(np.argmax(ratio), ratio.shape)
        out[kind] = {"ratio": float(ratio[i, j]), "t": float(traj.t[min(i, len(traj.t) - 1)]),
                     "joint": traj.joint_names[j]}
    return out


def to_json_dict(traj: Trajectory) -> dict:
    """A ROS trajectory_msgs/JointTrajectory-like layout (time_from_start in seconds)."""
    points = []
    for i in range(len(traj.t)):
        point = {"positions": traj.q[i].tolist(), "velocities": traj.qd[i].tolist(),
                 "accelerations": traj.qdd[i].tolist(), "time_from_start": float(traj.t[i])}
        if traj.tau is not None:
            point["effort"] = traj.tau[i].tolist()
        points.append(point)
    return {"joint_names": list(traj.joint_names), "points": points}


def write(traj_or_trajs, path: str, fmt: str) -> None:
    """Writes one trajectory or a list of them as npz, json (JointTrajectory-like) or csv."""
    trajs = traj_or_trajs if isinstance(traj_or_trajs, list) else [traj_or_trajs]
    if fmt == "npz":
        arrays = {}
        for i, tr in enumerate(trajs):
            for f in ("t", "s", "sdot", "q", "qd", "qdd", "jerk", "tau"):
                if getattr(tr, f) is not None:
                    arrays[f"{f}_{i}"] = getattr(tr, f)
        np.savez(path, joint_names=np.array(trajs[0].joint_names), n_paths=len(trajs), **arrays)
    elif fmt == "json":
        with open(path, "w") as f:
            json.dump({"trajectories": [to_json_dict(tr) for tr in trajs]}, f)
    elif fmt == "csv":
        with open(path, "w", newline="") as f:
            w = csv.writer(f)
            names = trajs[0].joint_names
            header = ["path", "t"] + [f"{k}_{n}" for k in ("q", "qd", "qdd") for n in names]
            if trajs[0].tau is not None:
                header += [f"tau_{n}" for n in names]
            w.writerow(header)
            for i, tr in enumerate(trajs):
                for r in range(len(tr.t)):
                    row = [i, repr(float(tr.t[r]))] + [repr(float(v)) for a in (tr.q, tr.qd, tr.qdd) for v in a[r]]
                    if tr.tau is not None:
                        row += [repr(float(v)) for v in tr.tau[r]]
                    w.writerow(row)
    else:
        raise ValueError(f"format: expected npz, json or csv, got {fmt!r}")

