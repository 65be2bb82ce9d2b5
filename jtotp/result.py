"""Named results with per-path status codes."""

from __future__ import annotations

import dataclasses
import enum

import numpy as np


class Status(enum.IntEnum):
    """Per-path outcome, stored as integers in `RetimeResult.status`."""

    OK = 0  # converged: the model gap is below tol
    INFEASIBLE = 1  # no speed profile satisfies the limits
    MAX_ITER = 2  # iteration cap reached; the best feasible iterate is returned
    INVALID_INPUT = 3  # this path's input is unusable (NaN, ...); the rest of the batch is unaffected
    SOLVER_ERROR = 4  # the LP solver failed; the best feasible iterate is returned


@dataclasses.dataclass(frozen=True)
class RetimeResult:
    """The time-optimal profile of one path, or of a batch (every array field then has a leading B).

    duration: motion time T; status: `Status` codes; message: one string per path; iterations: LPs solved
    (Newton steps with the IPM backend); gap: final relative model gap (with the IPM: the tolerance it reached). On the grid s (N+1,): x = sdot^2, sdot, t (time at each node), q, qd, qdd
    (N+1, dof), where qdd_k uses the forward sddot u_k = (x_{k+1} - x_k) / (2 Delta_k) and the end node u_{N-1}.
    jerk (N-1, dof): row k is the paper's jerk at node k, (qdd_{k+1} - qdd_k) / ((dt_k + dt_{k+1}) / 2).
    jerk_start (dof,): qdd_0 / (dt_0 / 2), the ramp from rest; jerk_end (2, dof): qdd_{N-1} / (dt_{N-1} / 2) and
    qdd_N / (dt_{N-1} / 2), the ramp to rest (bounded by the jerk limit when `boundary_jerk=True`).
    tau (N+1, dof), with a robot: m_k u_k + c_k x_k + g_k at the nodes (u as for qdd); None without one.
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
