"""Named results with per-path status codes."""

from __future__ import annotations

import dataclasses
import enum

import numpy as np

from . import constraints, limits as limits_mod, timing
from .backend import LPStatus
from .samples import Samples
from .slp import Solution


class Status(enum.IntEnum):
    """Per-path outcome, stored as integers in `RetimeResult.status`."""

    OK = 0  # converged: the model gap is below tol
    INFEASIBLE = 1  # no speed profile satisfies the limits
    MAX_ITER = 2  # iteration cap reached; the best feasible iterate is returned
    INVALID_INPUT = 3  # this path's input is unusable (NaN, ...); the rest of the batch is unaffected
    SOLVER_ERROR = 4  # the LP solver failed; the best feasible iterate is returned
    TIME_LIMIT = 5  # retime's time_limit ran out first; the best feasible iterate is returned


@dataclasses.dataclass(frozen=True)
class RetimeResult:
    """The time-optimal profile of one path, or of a batch (every array field then has a leading B).

    duration: motion time T; status: `Status` codes; message: one string per path; iterations: LPs solved
    (Newton steps with the IPM backend); gap: final relative model gap (with the IPM: the tolerance it reached). On the grid s (N+1,): x = sdot^2, sdot, t (time at each node), q, qd, qdd
    (N+1, dof), where qdd_k uses the forward sddot u_k = (x_{k+1} - x_k) / (2 Delta_k) and the end node u_{N-1}
    (with jerk_sides="both" under jerk or torque-rate limits the end segments' at the time law's level
    (4 u - u_e) / 3 instead, nodes 0, N-1 and N: `constraints.END_LEVEL`).
    jerk (N-1, dof): row k is the paper's jerk at node k, (qdd_{k+1} - qdd_k) / ((dt_k + dt_{k+1}) / 2).
    jerk_start (dof,): qdd_0 / (dt_0 / 2), the ramp from rest; jerk_end (2, dof): qdd_{N-1} / (dt_{N-1} / 2) and
    qdd_N / (dt_{N-1} / 2), the ramp to rest (bounded by the jerk limit when `boundary_jerk=True`); from and to a
    moving or accelerating end, (qdd_0 - E_0) / (dt_0 / 2) and (E_k - qdd_k) / (dt_{N-1} / 2), E the joint
    acceleration at the end's state (`constraints.values`). end_sddot (2,), where `retime` was given
    start_acceleration / end_acceleration: the ends' path accelerations sddot at s = 0 and s = 1 (else None: 0).
    tau (N+1, dof), with a robot: m_k u_k + c_k x_k + g_k at the nodes (u as for qdd), plus the joints' friction
    b q'_k sdot_k + f_c sign(q'_k) (`Robot.friction`); None without one.
    position_ok, with a robot that has joint ranges: whether the spline q(s), s in [0, 1], stays inside them,
    from each cubic segment's exact extrema (`jtotp.trajectory.position_fields`; a path given as samples: at its
    samples); position_violation says where it leaves them by the most (the message says it too). The status
    is not changed by it: the retiming is valid, the path is not.
    """

    duration: np.ndarray
    status: np.ndarray
    message: tuple | str
    iterations: np.ndarray
    gap: np.ndarray
    s: np.ndarray
    x: np.ndarray
    sdot: np.ndarray
    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    jerk: np.ndarray
    jerk_start: np.ndarray
    jerk_end: np.ndarray
    tau: np.ndarray | None = None  # joint torques at the nodes (N+1, dof), with a robot
    end_sddot: np.ndarray | None = None  # with start/end_acceleration: the ends' path accelerations sddot (2,)
    knots: np.ndarray | None = None  # the spline (for sample/check): knots (W,), coefficients (W-1, 4, dof)
    coeffs: np.ndarray | None = None
    grid_duration: np.ndarray | None = None  # with dense_check: the motion time before the dense repair (same jerk_sides)
    dense_ratio: np.ndarray | None = None  # with dense_check: the final worst dense value / limit
    dense_rounds: np.ndarray | None = None  # with dense_check: re-solves used
    position_ok: object = None  # with a robot's joint ranges: whether the spline stays inside them (bool or (B,) bool)
    position_violation: object = None  # with them: None, or per path None or {joint, value, s, lower, upper, joints}
    limits: object = None  # the Limits applied (torque filled in from the robot where it was None)
    robot: object = None

    def sample(self, rate_hz: float = 1000.0):
        """Control-rate samples (`jtotp.trajectory.Trajectory`); for a batch, arrays padded to the longest path
        with their `lengths`."""
        from .trajectory import sample

        return sample(self, rate_hz)

    def check(self, rate_hz: float = 1000.0) -> dict:
        """Worst |value| / limit per limit kind over dense samples at `rate_hz`, with when and which joint."""
        from .trajectory import check

        return check(self, rate_hz)

    @property
    def ok(self):
        """True where the path converged (bool, or a (B,) array)."""
        return np.asarray(self.status) == Status.OK

    @property
    def batched(self) -> bool:
        return np.ndim(self.duration) == 1

    def __len__(self) -> int:
        if not self.batched:
            raise TypeError("a single-path RetimeResult has no length")
        return len(self.duration)

    def __getitem__(self, i: int) -> "RetimeResult":
        """The i-th path of a batch as a single-path result."""
        if not self.batched:
            raise TypeError("a single-path RetimeResult cannot be indexed")
        fields = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        shared = ("limits", "robot")
        out = {k: (v if v is None or k in shared or (k == "s" and np.ndim(v) == 1) else v[i])
               for k, v in fields.items()}
        out["status"] = Status(int(out["status"]))
        if out["position_ok"] is not None:
            out["position_ok"] = bool(out["position_ok"])
        if self.limits is not None:
            out["limits"] = self.limits.path(i)
        return RetimeResult(**out)


PER_PATH_TUPLES = ("message", "knots", "coeffs", "position_violation")  # per path, but tuples (ragged or objects)


def concatenate(parts) -> RetimeResult:
    """One batched result of the batched results `parts`, their paths one after another (shards gathered in input
    order). They must share the grid and the robot; their limits become per-path rows where they differ."""
    parts = list(parts)
    if not parts or not all(p.batched for p in parts):
        raise ValueError("concatenate: expected one or more batched RetimeResults")
    first = parts[0]
    if any(p.s.shape != first.s.shape or not np.array_equal(p.s, first.s) for p in parts):
        raise ValueError("concatenate: the results have different grids s")
    if any(p.robot is not first.robot and (p.robot is None or first.robot is None or p.robot.key != first.robot.key)
           for p in parts):
        raise ValueError("concatenate: the results are of different robots")
    out = {}
    for f in dataclasses.fields(RetimeResult):
        values = [getattr(p, f.name) for p in parts]
        if f.name in ("s", "robot"):
            out[f.name] = values[0]
        elif f.name == "limits":
            out[f.name] = None if values[0] is None else limits_mod.concatenate(
                values, [len(p) for p in parts], first.q.shape[-1])
        elif all(v is None for v in values):
            out[f.name] = None
        elif any(v is None for v in values):
            raise ValueError(f"concatenate: {f.name} is given in some results and not in others")
        elif f.name in PER_PATH_TUPLES:
            out[f.name] = tuple(x for v in values for x in v)
        else:
            out[f.name] = np.concatenate(values)
    return RetimeResult(**out)


def status_of(sol: Solution, note: str) -> tuple[Status, str]:
    if sol.converged:
        return Status.OK, f"converged: model gap {sol.gap:.1e} after {sol.iterations} {sol.counted}"
    if sol.lp_status == LPStatus.INFEASIBLE:
        return Status.INFEASIBLE, "no speed profile satisfies the limits along this path" + note
    if sol.timed_out and sol.lp_status == LPStatus.OPTIMAL:
        return Status.TIME_LIMIT, sol.message or (f"time limit reached after {sol.iterations} {sol.counted} (gap "
                                                  f"{sol.gap:.1e}); best feasible iterate kept")
    if sol.lp_status == LPStatus.ERROR and sol.message:
        return Status.SOLVER_ERROR, sol.message
    if sol.lp_status == LPStatus.ERROR:
        return Status.SOLVER_ERROR, (f"the LP solver failed after {sol.iterations} {sol.counted}; best feasible "
                                     "iterate kept")
    return Status.MAX_ITER, sol.message or f"iteration cap reached (gap {sol.gap:.1e}); best feasible iterate kept"


def assemble(batch: Samples, outs, tau, single, accel=None, levelled: bool = False) -> RetimeResult:
    """The result of every path, computed for all of them at once from their profiles x (in seconds); `accel`
    (B, 2), optional: the ends' given path accelerations u_0, u_N in 1/s^2 (the ramps run from them); `levelled`:
    the end segments hold their level (`constraints.problem`), as the values at their nodes say."""
    b, n1 = len(outs), len(batch.s)
    delta = np.diff(batch.s)
    x, iterations = np.zeros((b, n1)), np.zeros(b, dtype=np.int64)
    status = np.array([int(st) for _, st, _ in outs])
    gap = np.where(status == Status.OK, 0.0, np.nan)
    for i, (solved, _, _) in enumerate(outs):
        if solved is not None:
            sol = solved[1]
            x[i], iterations[i], gap[i] = sol.x / tau[i] ** 2, sol.iterations, sol.gap  # seconds: x' = x tau^2
    dt = timing.segment_times(x, delta)
    dt = np.where(np.isfinite(dt), dt, 0.0)
    quantities = {"path": constraints.Affine(batch.dq, batch.ddq, np.zeros_like(batch.dq))}
    names = ("acceleration", "jerk", "jerk_ramps")
    if batch.dyn is not None:
        quantities["torque"] = constraints.torque_quantity(*batch.dyn, batch.dq, batch.friction)
        names = names + ("torque",)
    vals = constraints.values(quantities, delta, x, names, accel=accel, levelled=levelled)
    qdd, jerk, torque = vals["acceleration"], vals["jerk"], vals.get("torque")
    jerk_start, jerk_end = vals["jerk_ramps"]
    t = np.concatenate([np.zeros((b, 1)), np.cumsum(dt, axis=1)], axis=1)
    t[:, -1] = dt.sum(axis=1)  # the duration itself (pairwise summation), not the running sum's rounding of it
    sdot = np.sqrt(x)
    fields = dict(duration=t[:, -1], status=status, iterations=iterations, gap=gap, x=x, sdot=sdot, t=t,
                  qd=batch.dq * sdot[..., None], qdd=qdd, jerk=jerk, jerk_start=jerk_start, jerk_end=jerk_end,
                  tau=torque, end_sddot=None if accel is None else np.asarray(accel, np.float64))
    messages = tuple(msg for _, _, msg in outs)
    if single:
        fields = {k: None if v is None else np.asarray(v[0]) for k, v in fields.items()}
        fields["status"] = Status(int(fields["status"]))
        return RetimeResult(s=batch.s, q=batch.q[0], message=messages[0], **fields)
    return RetimeResult(s=batch.s, q=batch.q, message=messages, **fields)


def spline_fields(batch: Samples, single: bool) -> dict:
    """Knots/coefficients per path; merged paths have fewer waypoints, so a batch keeps them as tuples."""
    if batch.coeffs is None:
        return {}
    knots, coeffs = tuple(c[0] for c in batch.coeffs), tuple(c[1] for c in batch.coeffs)
    return dict(knots=knots[0], coeffs=coeffs[0]) if single else dict(knots=knots, coeffs=coeffs)


def multipliers(batch: Samples, outs, tau, names, moving: bool = False) -> dict:
    """KKT multipliers in seconds, per family, (B, ...) arrays shaped as `constraints.multiplier_shapes` (with
    `moving` ends, the floors' too); zero for paths that are not OK (their gradient is then zero). A row written
    G <= 0 in scaled units equals tau^2 G in seconds and T = tau T', hence multiplier = tau^3 x scaled
    multiplier."""
    n1, dof = len(batch.s), batch.dq.shape[-1]
    out = {k: np.zeros((len(outs),) + f) for k, f in constraints.multiplier_shapes(names, n1, dof, moving).items()}
    for i, (solved, status, _) in enumerate(outs):
        if solved is None or status != Status.OK:
            continue
        p, sol = solved
        f3 = tau[i] ** 3
        cap, *rows = constraints.active(p, sol.x)  # an inactive row's multiplier is 0 (not the solver's noise)
        out["cap"][i] = f3 * sol.duals.cap * cap
        if moving and p.x_floor is not None:  # active: within the rows' tolerance of its floor
            on = (p.x_floor > 0) & (sol.x - p.x_floor <= 1e-4 * p.x_floor)
            out["floor"][i] = f3 * sol.duals.floor * on
        for fam, mult, on in zip(p.second + p.third, sol.duals.second + sol.duals.third, rows[0] + rows[1]):
            out[fam.name][i][0][:, fam.joints] = f3 * mult[0] * on[0]
            out[fam.name][i][1][:, fam.joints] = f3 * mult[1] * on[1]
    return out
