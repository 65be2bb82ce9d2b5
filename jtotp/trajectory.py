"""Executable trajectories: control-rate samples along the geometric path, a dense limit check, exports.

The discrete profile has a constant sddot u_k on each segment, jumping at the nodes. The time law s(t) keeps the
node times and makes sddot(t) piecewise linear: each jump from u_{k-1} to u_k becomes a linear ramp over a window
centred on node k (half-width min(dt_{k-1}, dt_k) / 2), which keeps the speed gained across the node. Its jerk
after node k mixes the node's jump with segment k's own change of acceleration: the paper's discrete jerk (of the
accelerations with u_k) bounds the jump with segment k-1's change, and `jerk_sides="both"` (rows of the
accelerations with u_{k-1}) bounds this mix too. Under jerk or torque-rate limits the motion starts and stops
with ramps over dt/2 from and to the ends' path acceleration (sddot = 0, or the one `retime`'s start_acceleration /
end_acceleration give, `RetimeResult.end_sddot`), as the boundary rows assume, at levels (4 u - sddot_e) / 3 of
the end segments' u so that they gain and lose the same speed; with jerk_sides="both" the end segments' rows
bound that level (`constraints.END_LEVEL`), the paper's rows bound u. Without such limits no end has a ramp: the end segments hold their u from t = 0 and
up to t = T (a given end acceleration is then the sample at t = 0 or T: a step, as at every node, which the
limits allow without a jerk limit). The ramps cover less distance than the discrete first and last segments (the
windows shift s by O(du dt^2) too), so the integrated s falls short of 1 by about 0.45 / N on the bundled paths
on equal steps (0.02 / N on the dense check's grid, graded at the ends: `path.graded_grid`); s is rescaled by
that factor so that the motion ends exactly at s = 1, sdot = 0 at t = T. The dense check sees
the result. A path that starts or ends moving (`retime`'s start_velocity / end_velocity) starts at its sdot_0
(within the rescaling's O(1/N)). Under third-order limits s(t) is C2 with a piecewise-constant sdddot (without
them sddot steps at t = 0 and T), and q = path(s(t)) stays on the spline.
"""

from __future__ import annotations

import csv
import dataclasses
import json

import numpy as np

from . import constraints
from . import path as path_mod
from .limits import TOOL_KINDS, normalise
from .result import Status


@dataclasses.dataclass(frozen=True)
class Trajectory:
    """Samples on a uniform time grid (M,): s, sdot, sddot and q, qd, qdd, jerk (M, dof) (sddot and jerk are
    None for the grid points themselves, whose sddot is two-valued); tau (M, dof) with a robot, the motor's torque
    with the joints' friction (`Robot.friction`: b qd + f_c sign(q')); torque_rate (M-1, dof) by differences of
    the rigid-body torque (tau without friction, whose Coulomb term jumps where a joint reverses). position_ok: None without a robot's joint range, else whether every sample
    lies inside it (the spline may overshoot between waypoints). A batch's samples (`sample_batch`) carry a
    leading B on every array, padded to the longest path: path b has `lengths[b]` samples and then holds its
    last one (at rest, at t = T_b; torque rate 0); position_ok is then (B,). `lengths` is None for one path.
    tool_speed, tool_acceleration (M,): the norms of the robot's tool site's velocity and acceleration, where the
    limits bound one of them (else None)."""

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
    position_ok: bool | np.ndarray | None
    lengths: np.ndarray | None = None
    tool_speed: np.ndarray | None = None
    tool_acceleration: np.ndarray | None = None


def _breakpoints(res):
    """The time law's sddot as a piecewise-linear function of t: breakpoint times and values (see module doc).
    Without third-order limits no end has a ramp: sddot is its segment's u up to it (from or to its own sddot in
    a step at t = 0 or T, where one is given)."""
    t, dt = res.t, np.diff(res.t)
    u = np.diff(res.x) / (2 * np.diff(res.s))
    given = getattr(res, "end_sddot", None)
    ue = (0.0, 0.0) if given is None else tuple(float(v) for v in np.asarray(given))
    if len(u) == 1:  # one segment: ramp up and down at once
        return np.array([0.0, 0.5 * dt[0], t[-1]]), np.array([0.0, 2 * u[0], 0.0])
    # the ramps from and to the ends take dt/2 (as the boundary rows assume), from and to the ends' sddot; the
    # level keeps the segment's speed gain, and the end segments' rows bound it (`constraints.END_LEVEL`). Only
    # under third-order limits: else the end segments' u starts at once (exact).
    ramped = constraints.third_order(res.limits, res.robot is not None)
    # ramped over dt/2 from u_e to the level L, then L for dt/2: the segment's speed gain u dt if
    # L = (4 u - u_e) / 3 = END_LEVEL u - (END_LEVEL - 1) u_e
    end = lambda v, e: constraints.END_LEVEL * v - (constraints.END_LEVEL - 1) * e if ramped else v
    level = np.concatenate([[end(u[0], ue[0])], u[1:-1], [end(u[-1], ue[1])]])
    half = 0.5 * np.minimum(dt[:-1], dt[1:])  # window half-widths at the interior nodes
    times = np.concatenate([[0.0, 0.5 * dt[0]], np.stack([t[1:-1] - half, t[1:-1] + half], axis=1).reshape(-1),
                            [t[-1] - 0.5 * dt[-1], t[-1]]])
    values = np.concatenate([[ue[0], level[0]], np.stack([level[:-1], level[1:]], axis=1).reshape(-1),
                             [level[-1], ue[1]]])
    if not ramped:  # steps from and to the given sddot at t = 0 and T (zero-width pieces), where one is given
        step = [0.0] if ue[0] != 0 else []
        times = np.concatenate([[0.0], step, times[2:]])
        values = np.concatenate([[ue[0]] if step else [], [level[0]], values[2:]])
        step = [t[-1]] if ue[1] != 0 else []
        times, values = np.concatenate([times[:-2], [t[-1]], step]), np.concatenate([values[:-2], [level[-1]],
                                                                                       [ue[1]] if step else []])
    return times, values


def time_law(res, t):
    """s, sdot, sddot, sdddot at the times t (M,) of a single-path result."""
    bt, bv = _breakpoints(res)
    width = np.diff(bt)
    slope = np.divide(np.diff(bv), width, out=np.zeros_like(width), where=width > 0)
    # exact integration piece by piece: sdot and s at the breakpoints, from the start's sdot
    v = np.sqrt(res.x[0]) + np.concatenate([[0.0], np.cumsum(0.5 * (bv[:-1] + bv[1:]) * width)])
    pos = np.concatenate([[0.0], np.cumsum(v[:-1] * width + bv[:-1] * width**2 / 2 + slope * width**3 / 6)])
    i = np.clip(np.searchsorted(bt, t, side="right") - 1, 0, len(width) - 1)
    i = np.where(t <= bt[0], 0, i)  # t = 0 is the start's own state (before a step there, `_breakpoints`)
    d = np.clip(t - bt[i], 0.0, width[i])
    jerk = slope[i]
    acc = np.where(t >= bt[-1], bv[-1], bv[i] + jerk * d)  # and t = T the end's
    vel = v[i] + bv[i] * d + jerk * d**2 / 2
    # from the end on, the end itself: the last piece's sum differs from the cumulative one by rounding
    s = np.where(t >= bt[-1], pos[-1], pos[i] + v[i] * d + bv[i] * d**2 / 2 + jerk * d**3 / 6)
    # rescaled so that the motion ends at exactly s = 1 (see the module doc); pos[-1] / pos[-1] is 1, a
    # product with 1 / pos[-1] need not be
    scale = pos[-1]
    return np.clip(s / scale, 0.0, 1.0), np.maximum(vel / scale, 0.0), acc / scale, jerk / scale


def sample_batch(res, rate_hz: float = 1000.0) -> Trajectory:
    """Samples every path of a batched result at `rate_hz` (as `sample` does one), padded to the longest (see
    `Trajectory`)."""
    trajs = [sample(res[i], rate_hz) for i in range(len(res))]
    lengths = np.array([len(tr.t) for tr in trajs])
    m = int(lengths.max())
    hold = lambda a: np.concatenate([a, np.repeat(a[-1:], m - len(a), axis=0)])
    rest = lambda a: np.concatenate([a, np.zeros((m - 1 - len(a),) + a.shape[1:])])  # torque rate at rest: 0
    arrays = [f.name for f in dataclasses.fields(Trajectory)
              if f.name not in ("joint_names", "position_ok", "lengths")]
    fields = {f: None if getattr(trajs[0], f) is None else
              np.stack([(rest if f == "torque_rate" else hold)(getattr(tr, f)) for tr in trajs]) for f in arrays}
    ok = None if trajs[0].position_ok is None else np.array([tr.position_ok for tr in trajs])
    return Trajectory(lengths=lengths, joint_names=trajs[0].joint_names, position_ok=ok, **fields)


def tool_limited(limits) -> bool:
    """Whether `limits` bound the tool site's speed or acceleration (then the samples carry them)."""
    return limits is not None and any(getattr(limits, k) is not None for k in TOOL_KINDS)


def sample(res, rate_hz: float = 1000.0, terms=None) -> Trajectory:
    """Samples a single-path result at `rate_hz` (the last sample is at exactly t = T); a batched result gives
    its paths' samples padded to the longest (see `sample_batch`). `terms` (a `path_terms.PathTerms` of this
    path): the dynamics coefficients from its interpolants instead of the dynamics at each sample."""
    if res.batched:
        return sample_batch(res, rate_hz)
    if res.knots is None:
        raise ValueError("sample needs the spline: it is available for paths given as waypoints, not SampledPath")
    if not rate_hz > 0:
        raise ValueError(f"rate_hz must be positive, got {rate_hz!r}")
    T = float(res.duration)
    t = np.append(np.arange(0.0, T, 1.0 / rate_hz), T) if T > 0 else np.zeros(1)
    s, sd, sdd, sddd = time_law(res, t) if T > 0 else (np.zeros(1),) * 4
    p = path_mod.evaluate_spline(np.asarray(res.knots, np.float64), np.asarray(res.coeffs, np.float64), s)
    q, d1, d2, d3 = p.q, p.dq, p.ddq, p.dddq
    col = lambda a: a[:, None]
    qd = d1 * col(sd)
    qdd = d2 * col(sd**2) + d1 * col(sdd)
    jerk = d3 * col(sd**3) + 3 * d2 * col(sd * sdd) + d1 * col(sddd)
    tau = rate = position_ok = tool_speed = tool_acceleration = None
    names = tuple(f"q{j}" for j in range(q.shape[1]))
    if res.robot is not None:
        interpolated = None if terms is None else terms(s)
        coefficients = res.robot.coefficients(q, d1, d2) if terms is None else interpolated[0]
        torques = constraints.dynamic_quantities(*coefficients, d1, res.robot.friction)
        tau = torques["torque"].at(sd**2, sdd)
        rigid = torques["rigid_torque"].at(sd**2, sdd)
        rate = np.diff(rigid, axis=0) / col(np.diff(t)) if len(t) > 1 else np.zeros((0, q.shape[1]))
        names = res.robot.joint_names
        position_ok = bool(np.all(q >= res.robot.position_lower - 1e-12) and np.all(q <= res.robot.position_upper + 1e-12))
        if tool_limited(res.limits):
            v, a = res.robot.tool_coefficients(q, d1, d2) if terms is None else interpolated[1]
            tool_speed = np.linalg.norm(v, axis=-1) * sd
            tool_acceleration = np.linalg.norm(a * col(sd**2) + v * col(sdd), axis=-1)
    return Trajectory(t=t, s=s, sdot=sd, sddot=sdd, q=q, qd=qd, qdd=qdd, jerk=jerk, tau=tau, torque_rate=rate,
                      joint_names=names, position_ok=position_ok, tool_speed=tool_speed,
                      tool_acceleration=tool_acceleration)


def _ratios(res, traj: Trajectory) -> dict:
    """{kind: (value / limit (M', dof), sample times (M',))} for each limited kind; torque rate, a difference of
    samples, is placed at the first sample of each pair. The torque's limit falls with the joint's speed by
    `torque_speed_slope` k: its ratio is the larger of (tau + k |qd|) / upper and (tau - k |qd|) / lower."""
    bounds = normalise(res.limits, traj.q.shape[1])
    norm = lambda v: None if v is None else v[:, None]  # one column: the tool point's
    values = {"velocity": traj.qd, "acceleration": traj.qdd, "jerk": traj.jerk, "torque": traj.tau,
              "torque_rate": traj.torque_rate, "tool_speed": norm(traj.tool_speed),
              "tool_acceleration": norm(traj.tool_acceleration)}
    out = {}
    for kind, v in values.items():
        if v is None or not bounds.has(kind) or not len(v):
            continue
        with np.errstate(divide="ignore", invalid="ignore"):
            if kind == "torque" and bounds.slope is not None:
                w = bounds.slope * np.abs(traj.qd)
                ratio = np.maximum((v + w) / bounds.upper[kind], (v - w) / bounds.lower[kind])
            else:
                ratio = np.where(v >= 0, v / bounds.upper[kind], v / bounds.lower[kind])
        out[kind] = np.where(np.isfinite(ratio), ratio, 0.0), traj.t[:len(v)]
    return out


def check(res, rate_hz: float = 1000.0) -> dict:
    """For each limited kind, {'ratio': worst value / limit over the dense samples, 't': when, 'joint': which
    ("tool" for the tool kinds)}."""
    traj = sample(res, rate_hz)
    out = {}
    for kind, (ratio, t) in _ratios(res, traj).items():
        i, j = np.unravel_index(np.argmax(ratio), ratio.shape)
        joint = "tool" if kind in TOOL_KINDS else traj.joint_names[j]
        out[kind] = {"ratio": float(ratio[i, j]), "t": float(t[i]), "joint": joint}
    return out


def node_ratios(res, rate_hz: float = 1000.0, terms=None) -> dict:
    """{kind: (N+1, dof)}: the worst dense value / limit over the samples in the segments next to each node (a
    sample in segment k counts for nodes k and k + 1), for the dense-check repair (`terms`: as `sample`'s)."""
    traj = sample(res, rate_hz, terms)
    n1 = len(res.s)
    out = {}
    for kind, (ratio, t) in _ratios(res, traj).items():
        seg = np.clip(np.searchsorted(res.t, t, side="right") - 1, 0, n1 - 2)  # non-decreasing, as t
        hit, start = np.unique(seg, return_index=True)
        per = np.zeros((n1 - 1, ratio.shape[1]))
        per[hit] = np.maximum.reduceat(ratio, start, axis=0)  # each segment's worst (ufunc.at took 3x longer)
        worst = np.zeros((n1, ratio.shape[1]))
        worst[:-1] = per
        worst[1:] = np.maximum(worst[1:], per)
        out[kind] = worst
    return out


POSITION_TOL = 1e-12  # joint units; as `Trajectory.position_ok`


def spline_extrema(knots, coeffs):
    """Exact per-joint extrema of cubic splines over s in [0, 1], for knots (..., W) and coefficients
    (..., W-1, 4, dof): (lowest (..., dof), its s (..., dof), highest (..., dof), its s (..., dof)). Each
    segment's extrema lie at its ends or at the real roots of q' inside it, where they are evaluated (the roots
    are clipped to the segment, which only adds candidates inside it)."""
    knots, coeffs = np.asarray(knots, np.float64), np.asarray(coeffs, np.float64)
    h = np.diff(knots, axis=-1)[..., None]  # (..., W-1, 1)
    c0, c1, c2, c3 = (coeffs[..., p, :] for p in range(4))  # (..., W-1, dof): sum_p c_p (s - knot)**p
    a, b, c = 3 * c3, 2 * c2, c1  # q' = a d^2 + b d + c
    with np.errstate(divide="ignore", invalid="ignore"):
        disc = b * b - 4 * a * c
        half = -0.5 * (b + np.copysign(np.sqrt(np.maximum(disc, 0.0)), b))  # the stable quadratic formula
        quad = np.where(disc >= 0, 1.0, np.nan)
        r1 = np.where(a != 0, half / a * quad, -c / b)
        r2 = np.where(a != 0, c / half * quad, -c / b)
    d = np.stack([np.zeros_like(c0), np.broadcast_to(h, c0.shape), r1, r2], axis=-3)  # (..., 4, W-1, dof)
    d = np.clip(np.nan_to_num(d, nan=0.0), 0.0, h[..., None, :, :])
    value = c0[..., None, :, :] + d * (c1[..., None, :, :] + d * (c2[..., None, :, :] + d * c3[..., None, :, :]))
    lead, dof = value.shape[:-3], value.shape[-1]
    flat_v = value.reshape(lead + (-1, dof))
    flat_s = (knots[..., None, :-1, None] + d).reshape(lead + (-1, dof))
    lo, hi = np.argmin(flat_v, axis=-2)[..., None, :], np.argmax(flat_v, axis=-2)[..., None, :]
    at = lambda v, i: np.take_along_axis(v, i, axis=-2)[..., 0, :]
    return at(flat_v, lo), np.minimum(at(flat_s, lo), 1.0), at(flat_v, hi), np.minimum(at(flat_s, hi), 1.0)


def _violation(lower, upper, names, excess, lo, s_lo, hi, s_hi):
    """{joint, value, s, lower, upper, joints} for the joint that leaves its range by the most (`joints`: every
    joint that leaves it), from one path's excess over its range (dof,) (max(lower - lo, hi - upper)), its
    extrema (dof,) and their s."""
    j = int(np.argmax(excess))
    value, where = (lo[j], s_lo[j]) if lower[j] - lo[j] >= hi[j] - upper[j] else (hi[j], s_hi[j])
    return {"joint": names[j], "value": float(value), "s": float(where), "lower": float(lower[j]),
            "upper": float(upper[j]), "joints": [names[k] for k in np.flatnonzero(excess > POSITION_TOL)]}


def _extrema(knots, coeffs, q, s):
    """(lo, s_lo, hi, s_hi), each (B, dof), of paths: from each spline's exact extrema (`spline_extrema`, for the
    paths of one waypoint count at once), or, for paths given as samples (no spline: knots None), from their
    samples q (B, N+1, dof) at the grid s ((N+1,) or (B, N+1))."""
    b, dof = q.shape[0], q.shape[-1]
    out = [np.zeros((b, dof)) for _ in range(4)]
    s = np.broadcast_to(s, q.shape[:2])  # read only for paths given as samples
    groups = {}
    for i, k in enumerate(knots):
        groups.setdefault(None if k is None else len(k), []).append(i)
    for w, idx in groups.items():
        idx = np.array(idx)
        if w is None:
            qi, si, rows, cols = q[idx], s[idx], np.arange(len(idx))[:, None], np.arange(dof)
            i_lo, i_hi = np.argmin(qi, axis=1), np.argmax(qi, axis=1)
            parts = qi[rows, i_lo, cols], si[rows, i_lo], qi[rows, i_hi, cols], si[rows, i_hi]
        else:
            parts = spline_extrema(np.stack([knots[i] for i in idx]), np.stack([coeffs[i] for i in idx]))
        for o, p in zip(out, parts):
            o[idx] = p
    return out


def describe_position(v: dict) -> str:
    """One line for a `position_violation` record."""
    others = [n for n in v["joints"] if n != v["joint"]]
    more = f" (also out of range: {', '.join(repr(n) for n in others)})" if others else ""
    return (f"outside the joint range: joint {v['joint']!r} reaches {v['value']:.4f} at s = {v['s']:.3f}, its range is "
            f"[{v['lower']:.4f}, {v['upper']:.4f}]{more}")


def position_fields(res) -> dict:
    """`RetimeResult` fields for the robot's joint position ranges: `position_ok` (bool, or (B,) bool) whether the
    spline stays inside every joint's range (from its exact extrema, `spline_extrema`; within POSITION_TOL), and
    `position_violation` (None, or one per path: None or a dict joint, value, s, lower, upper, joints), with a
    note appended to the message of each path outside. {} without a robot or without finite ranges. A path with
    invalid input has no spline and counts as inside. The status is unchanged: the retiming itself is valid."""
    robot = res.robot
    if robot is None or not np.any(np.isfinite(robot.position_lower) | np.isfinite(robot.position_upper)):
        return {}
    single = not res.batched
    status = np.atleast_1d(np.asarray(res.status))
    messages = [res.message] if single else list(res.message)
    knots = [res.knots] if single else (res.knots or [None] * len(status))
    coeffs = [res.coeffs] if single else (res.coeffs or [None] * len(status))
    q = np.asarray(res.q)[None] if single else np.asarray(res.q)
    s = np.asarray(res.s)
    ok, where = np.ones(len(status), bool), [None] * len(status)
    check = np.flatnonzero(status != Status.INVALID_INPUT)  # a path with invalid input has no spline
    if check.size:
        lo, s_lo, hi, s_hi = _extrema([knots[i] for i in check], [coeffs[i] for i in check], q[check],
                                      s[check] if s.ndim == 2 else s)
        lower, upper = robot.position_lower, robot.position_upper
        excess = np.maximum(lower - lo, hi - upper)  # (paths, dof): > POSITION_TOL outside the range
        for k in np.flatnonzero(np.any(excess > POSITION_TOL, axis=1)):
            i = check[k]
            where[i] = _violation(lower, upper, robot.joint_names, excess[k], lo[k], s_lo[k], hi[k], s_hi[k])
            ok[i] = False
            messages[i] = f"{messages[i]}; {describe_position(where[i])}"
    if single:
        return dict(position_ok=bool(ok[0]), position_violation=where[0], message=messages[0])
    return dict(position_ok=ok, position_violation=tuple(where), message=tuple(messages))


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


def grid_trajectory(res) -> Trajectory:
    """A single-path result's grid points as a `Trajectory` (sddot and jerk None: sddot is two-valued there)."""
    names = res.robot.joint_names if res.robot is not None else tuple(f"q{j}" for j in range(np.shape(res.q)[-1]))
    return Trajectory(t=res.t, s=res.s, sdot=res.sdot, sddot=None, q=res.q, qd=res.qd, qdd=res.qdd, jerk=None,
                      tau=res.tau, torque_rate=None, joint_names=names, position_ok=res.position_ok)


# the arrays written per sample, in this order (those that are None for every path are left out)
SAMPLED = ("t", "s", "sdot", "sddot", "q", "qd", "qdd", "jerk", "tau")


def entries(res, rate_hz: float | None = None) -> list[dict]:
    """One dict per path of `res` (single or batched), in input order: index, status (`Status`), message,
    duration (None unless OK), position_ok (None without joint ranges), position_violation and trajectory: its
    samples at `rate_hz` (None: the grid points), None unless the path is OK."""
    items = [res[i] for i in range(len(res))] if res.batched else [res]
    out = []
    for i, r in enumerate(items):
        ok = Status(int(r.status)) == Status.OK
        traj = (sample(r, rate_hz) if rate_hz else grid_trajectory(r)) if ok else None
        out.append({"index": i, "status": Status(int(r.status)), "message": str(r.message),
                    "duration": float(r.duration) if ok else None, "position_ok": r.position_ok,
                    "position_violation": r.position_violation, "trajectory": traj})
    return out


def _limit_arrays(limits, dof, n_paths=None) -> dict:
    """{kind: (lower, upper)} of the limited kinds, each (dof,) or (B, dof), +-inf where unlimited."""
    if limits is None:
        return {}
    bounds = normalise(limits, dof, n_paths=n_paths)
    return {k: (np.asarray(bounds.lower[k], float), np.asarray(bounds.upper[k], float)) for k in bounds.lower
            if bounds.has(k)}


def write_result(res, path: str, fmt: str, rate_hz: float | None = None, extra: dict | None = None) -> None:
    """Writes every path of `res` in input order, each with its index, status and message; a path that is not OK
    keeps its slot with no samples. `rate_hz`: samples at that rate, else the grid points. `extra`: more npz
    arrays (npz only). Layouts: README, Command line."""
    dof = np.shape(res.q)[-1]
    names = res.robot.joint_names if res.robot is not None else tuple(f"q{j}" for j in range(dof))
    limits = _limit_arrays(res.limits, dof, len(res) if res.batched else None)
    _write(entries(res, rate_hz), path, fmt, names, limits, rate_hz, extra or {})


def write(traj_or_trajs, path: str, fmt: str) -> None:
    """Writes one trajectory or a list of them (as paths 0, 1, ..., status OK) in `write_result`'s layouts."""
    trajs = traj_or_trajs if isinstance(traj_or_trajs, list) else [traj_or_trajs]
    items = [{"index": i, "status": Status.OK, "message": "", "duration": float(tr.t[-1]),
              "position_ok": tr.position_ok, "position_violation": None, "trajectory": tr}
             for i, tr in enumerate(trajs)]
    rate = 1 / float(np.diff(trajs[0].t[:2])[0]) if trajs[0].sddot is not None and len(trajs[0].t) > 2 else None
    _write(items, path, fmt, tuple(trajs[0].joint_names), {}, rate, {})


def _finite_or_none(a):
    return [None if not np.isfinite(v) else float(v) for v in np.ravel(a)] if np.ndim(a) == 1 else \
        [_finite_or_none(row) for row in a]


def _write(items, path, fmt, names, limits, rate_hz, extra):
    trajs = [e["trajectory"] for e in items]
    present = [f for f in SAMPLED if any(tr is not None and getattr(tr, f) is not None for tr in trajs)]
    if fmt == "npz":
        b, dof = len(items), len(names)
        lengths = np.array([0 if tr is None else len(tr.t) for tr in trajs], np.int64)
        m = int(lengths.max(initial=0))
        arrays = {}
        for f in present:
            shape = (b, m) if f in ("t", "s", "sdot", "sddot") else (b, m, dof)
            a = np.full(shape, np.nan)
            for i, tr in enumerate(trajs):
                if tr is not None:
                    a[i, :lengths[i]] = getattr(tr, f)
            arrays[f] = a
        if any(e["position_ok"] is not None for e in items):
            arrays["position_ok"] = np.array([True if e["position_ok"] is None else bool(e["position_ok"])
                                             for e in items])
        for kind, (lo, hi) in limits.items():
            arrays[f"lower_{kind}"], arrays[f"upper_{kind}"] = lo, hi
        with open(path, "wb") as f:  # a file object: np.savez would append ".npz" to any other name
            np.savez_compressed(
                f, index=np.array([e["index"] for e in items], np.int64),
                status=np.array([int(e["status"]) for e in items], np.int64),
                status_name=np.array([e["status"].name for e in items], dtype=str),
                message=np.array([e["message"] for e in items], dtype=str),
                duration=np.array([np.nan if e["duration"] is None else e["duration"] for e in items], float),
                position_violation=np.array([describe_position(e["position_violation"]) if e["position_violation"]
                                             else "" for e in items], dtype=str),
                lengths=lengths, joint_names=np.array(names, dtype=str),
                rate_hz=np.float64(np.nan if rate_hz is None else rate_hz), **arrays, **extra)
    elif fmt == "json":
        out = []
        for e, tr in zip(items, trajs):
            entry = {k: e[k] for k in ("index", "message", "duration", "position_ok", "position_violation")}
            entry["status"] = e["status"].name
            entry.update(to_json_dict(tr) if tr is not None else {"joint_names": list(names), "points": []})
            entry["s"] = [] if tr is None else tr.s.tolist()
            entry["sdot"] = [] if tr is None else tr.sdot.tolist()
            entry["jerk"] = None if tr is None or tr.jerk is None else tr.jerk.tolist()
            out.append(entry)
        doc = {"joint_names": list(names), "rate_hz": rate_hz,
               "limits": {k: {"lower": _finite_or_none(lo), "upper": _finite_or_none(hi)}
                          for k, (lo, hi) in limits.items()},
               "trajectories": out}
        with open(path, "w") as f:
            json.dump(doc, f, allow_nan=False)
    elif fmt == "csv":
        columns = [f for f in present if f in ("t", "s", "sdot")]
        joint_cols = [f for f in present if f in ("q", "qd", "qdd", "jerk", "tau")]
        with open(path, "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(["path", "status", "message"] + columns + [f"{k}_{n}" for k in joint_cols for n in names])
            width = len(columns) + len(joint_cols) * len(names)
            for e, tr in zip(items, trajs):
                head = [e["index"], e["status"].name]
                if tr is None:
                    w.writerow(head + [e["message"]] + [""] * width)
                    continue
                for r in range(len(tr.t)):
                    row = [repr(float(getattr(tr, c)[r])) for c in columns]
                    row += [repr(float(v)) for k in joint_cols for v in getattr(tr, k)[r]]
                    w.writerow(head + [e["message"] if r == 0 else ""] + row)
    else:
        raise ValueError(f"format: expected npz, json or csv, got {fmt!r}")
