"""A path's start and end states: the user's `start_velocity` / `end_velocity` (joint velocities parallel to the
path's tangent) or `start_speed` / `end_speed` (joint speeds |qd| along it), checked once here for every entry
point (`retime`, `motion_time`, `jtotp.distributed`, the command line), and their x = sdot^2 at s = 0 and s = 1,
which the constraint rows start from (`constraints.batch_problems`'s `ends`, `sensitivity`'s Lagrangian); and
`retime`'s `start_acceleration` / `end_acceleration` (joint accelerations along the path, q'' sdot^2 + q' sddot),
checked against the path here too, and their path acceleration u = sddot at s = 0 and s = 1 (`Ends.u`,
`constraints.batch_problems`'s `accel`), from which the third-order ramps run.

Both backends take moving ends and given accelerations (the rows carry them: `constraints.problem`).
`Ends.take` slices per-path values with their paths (shards, groups)."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

ANGLE_TOL = 1e-6  # rad: how far a start or end velocity may point off the path's tangent
ACCEL_TOL = 1e-6  # how far (relative to its size) a start or end acceleration may lie off the path's
NAMES = ("start_velocity", "end_velocity", "start_speed", "end_speed")
ACCEL_NAMES = ("start_acceleration", "end_acceleration")
GIVEN = ("start_speed", "end_speed") + ACCEL_NAMES  # what `motion_time` takes and differentiates


def pop_given(kwargs: dict) -> dict:
    """The end states given in `retime`'s keyword arguments (`NAMES`, `ACCEL_NAMES`; None: not given), popped."""
    return {k: v for k in NAMES + ACCEL_NAMES if (v := kwargs.pop(k, None)) is not None}


def _traced(value) -> bool:
    return any(isinstance(leaf, jax.core.Tracer) for leaf in jax.tree_util.tree_leaves(value))


def check_state(value, name: str, shape: tuple, joints: bool):
    """A given start/end state broadcast to `shape` (None: not given, at rest): a joint speed |qd| (`joints`
    False: a number or one per path, `shape` the paths' batch, finite and >= 0) or joint velocities or
    accelerations (`joints` True: (dof,) or one row per path, `shape` = batch + (dof,), finite). A traced value
    (`motion_time` differentiates in it) stays a JAX array and only its shape is checked; a concrete one is a
    numpy array (a Python number never enters a program through a jax operation)."""
    if value is None:
        return None
    shape, traced = tuple(shape), _traced(value)
    v = jnp.asarray(value, jnp.float64) if traced else np.asarray(value, np.float64)
    if v.shape not in ((shape[-1:] if joints else ()), shape):
        what = "accelerations" if name.endswith("acceleration") else "velocities"
        raise ValueError(f"{name}: expected joint {what} of shape {shape[-1:]} or {shape}, got {v.shape}" if joints
                         else f"{name}: expected a joint speed [rad/s] or one per path {shape}, got shape {v.shape}")
    if not traced and not np.all(np.isfinite(v) & (joints | (v >= 0))):
        raise ValueError(f"{name} contains NaN or inf" if joints else
                         f"{name} must be finite and >= 0 (a joint speed |qd| along the path), got {v.tolist()}")
    return (jnp if traced else np).broadcast_to(v, shape)


def u_of_acceleration(a, tangent, curvature, x, xp=np):
    """u = sddot (...,) of joint accelerations a (..., dof) along tangents q' and curvatures q'' (..., dof) at an
    end of x = sdot^2 (...,): the component of a - q'' x along q', (a - q'' x) . q' / |q'|^2 (0 where q' = 0);
    numpy, or jax.numpy with `xp=jnp` (differentiable). `acceleration_u` checks the rest."""
    nt2 = xp.sum(tangent * tangent, axis=-1)
    along = xp.sum((a - curvature * x[..., None]) * tangent, axis=-1)
    return xp.where(nt2 > 0, along / xp.where(nt2 > 0, nt2, 1.0), 0.0)


def x_of_speed(speed, norm, xp=np):
    """x = sdot^2 of joint speeds |qd| along tangents of norm |q'|: (speed / |q'|)^2, 0 where |q'| = 0 (numpy, or
    jax.numpy with `xp=jnp`: differentiable in both)."""
    return xp.where(norm > 0, speed / xp.where(norm > 0, norm, 1.0), 0.0) ** 2


def _cusp(name: str, i: int, where: str) -> ValueError:
    return ValueError(f"{name} of path {i} moves, but the path's tangent q' at {where} is zero (a cusp): the path "
                      "cannot be entered or left there at a nonzero speed")


def speed_x(speed, tangent, name: str, where: str):
    """x = sdot^2 (B,) of joint speeds |qd| (B,) along the path's tangents q' (B, dof) at one end."""
    nt = np.linalg.norm(tangent, axis=1)
    bad = (speed > 0) & (nt == 0)
    if np.any(bad):
        raise _cusp(name, int(np.argmax(bad)), where)
    return x_of_speed(speed, nt)


def acceleration_u(a, tangent, curvature, x, name: str, where: str, end: int):
    """u = sddot (B,) of joint accelerations a (B, dof) at one end of the path, whose tangents q' and curvatures
    q'' (B, dof) there and the end's x = sdot^2 (B,) are given: a = q'' x + q' u, so u = (a - q'' x) . q' / |q'|^2
    and the rest of a - q'' x (its component off q') must be zero. A ValueError names the path, the size of the
    mismatch (within ACCEL_TOL of the largest of |a|, |q'' x| and |q' u|) and what the acceleration must be; and
    one at rest whose u points backwards (u < 0 at the start, u > 0 at the end: the path would be left or
    entered in reverse)."""
    u = u_of_acceleration(a, tangent, curvature, x)
    off = a - curvature * x[:, None] - tangent * u[:, None]
    size = np.maximum.reduce([np.linalg.norm(a, axis=1), np.linalg.norm(curvature * x[:, None], axis=1),
                              np.linalg.norm(tangent * u[:, None], axis=1)])
    mismatch = np.linalg.norm(off, axis=1)
    for i in np.flatnonzero(mismatch > ACCEL_TOL * size):
        must = curvature[i] * x[i] + tangent[i] * u[i]
        raise ValueError(
            f"{name} of path {i} is not an acceleration along the path at {where}: its component off the tangent "
            f"q' is {mismatch[i]:.6g} away from q'' sdot^2's (relative {mismatch[i] / size[i]:.3g}, tolerance "
            f"{ACCEL_TOL:g}). A joint acceleration along the path is q'' sdot^2 + q' sddot; with sdot^2 = "
            f"{x[i]:.6g} and the given one's sddot = {u[i]:.6g} along q' it must be {np.round(must, 12).tolist()}, "
            f"got {a[i].tolist()}")
    backwards = (x <= 0) & ((u < 0) if end == 0 else (u > 0))
    if np.any(backwards):
        i = int(np.argmax(backwards))
        raise ValueError(f"{name} of path {i} is at rest at {where} with sddot = {u[i]:.6g}, which would "
                         f"{'leave' if end == 0 else 'enter'} the path backwards: from rest it must point "
                         f"{'forward' if end == 0 else 'backward'} along q' (sddot {'>=' if end == 0 else '<='} 0)")
    return u


def velocity_sdot(v, tangent, name: str, where: str):
    """sdot (B,) of joint velocities v (B, dof) along the path's tangents q' (B, dof) at one end: v = q' sdot,
    sdot >= 0; a ValueError names the angle between v and q' where they are not parallel (within ANGLE_TOL)."""
    nv, nt = np.linalg.norm(v, axis=1), np.linalg.norm(tangent, axis=1)
    out = np.zeros(len(v))
    for i in np.flatnonzero(nv > 0):
        if nt[i] == 0:
            raise _cusp(name, int(i), where)
        angle = float(np.arccos(np.clip(v[i] @ tangent[i] / (nv[i] * nt[i]), -1.0, 1.0)))
        if angle > ANGLE_TOL:
            raise ValueError(f"{name} of path {i} is {np.degrees(angle):.6g} degrees ({angle:.3g} rad) off the "
                             f"path's tangent at {where}; it must be parallel to q' there (within {ANGLE_TOL:g} "
                             "rad) and point forward along the path")
        out[i] = v[i] @ tangent[i] / nt[i] ** 2
    return out


@dataclasses.dataclass(frozen=True)
class Ends:
    """A batch's given end states, checked against its shape: per end (start, end) a velocity (B, dof), a speed
    (B,), or neither (None: at rest); and an acceleration (B, dof) or None (the path's at constant speed, zero at
    rest)."""

    velocity: tuple = (None, None)
    speed: tuple = (None, None)
    acceleration: tuple = (None, None)

    @property
    def given(self) -> bool:
        return any(v is not None for v in self.velocity + self.speed)

    @property
    def moving(self) -> bool:
        """Whether some path's end moves or accelerates (a given zero is rest; an acceleration given nonzero
        needs the ends' rows even from rest)."""
        return any(v is not None and np.any(v != 0) for v in self.velocity + self.speed + self.acceleration)

    @property
    def accelerating(self) -> bool:
        """Whether an acceleration is given (its path acceleration u may be nonzero: `u`)."""
        return any(v is not None for v in self.acceleration)

    def kwargs(self) -> dict:
        """The given ones as `retime`'s keyword arguments."""
        values = dict(zip(NAMES + ACCEL_NAMES, self.velocity + self.speed + self.acceleration))
        return {k: v for k, v in values.items() if v is not None}

    def take(self, index) -> dict:
        """The given ones of the paths `index` (a slice or indices), as `retime`'s keyword arguments."""
        return {k: np.asarray(v)[index] for k, v in self.kwargs().items()}

    def x(self, tangents, valid):
        """x_0, x_N (B, 2) (sdot^2 at s = 0 and s = 1, in seconds) from the tangents q' (B, 2, dof) at the ends;
        a path that is not valid (NaN waypoints) rests. A ValueError names the first path whose velocity is not
        parallel to its tangent, or that moves at a cusp."""
        out = np.zeros((len(valid), 2))
        for e, where in ((0, "s = 0"), (1, "s = 1")):
            end = ("start", "end")[e]
            if self.velocity[e] is not None:
                v = np.where(valid[:, None], self.velocity[e], 0.0)
                out[:, e] = velocity_sdot(v, tangents[:, e], f"{end}_velocity", where) ** 2
            if self.speed[e] is not None:
                out[:, e] = speed_x(np.where(valid, self.speed[e], 0.0), tangents[:, e], f"{end}_speed", where)
        return out

    def u(self, tangents, curvatures, x, valid):
        """u_0, u_N (B, 2) (sddot at s = 0 and s = 1, in 1/s^2) of the given accelerations (0 where none is
        given: the path's acceleration at constant speed), from the tangents q' and curvatures q'' (B, 2, dof) at
        the ends and the ends' x (B, 2) (`x`); a path that is not valid rests. A ValueError names the first
        path whose acceleration is not along the path (`acceleration_u`)."""
        out = np.zeros((len(valid), 2))
        for e, where in ((0, "s = 0"), (1, "s = 1")):
            if self.acceleration[e] is not None:
                a = np.where(valid[:, None], self.acceleration[e], 0.0)
                out[:, e] = acceleration_u(a, np.where(valid[:, None], tangents[:, e], 0.0),
                                           np.where(valid[:, None], curvatures[:, e], 0.0),
                                           np.where(valid, x[:, e], 0.0), f"{('start', 'end')[e]}_acceleration",
                                           where, e)
        return out


def check(shape, start_velocity=None, end_velocity=None, start_speed=None, end_speed=None,
          start_acceleration=None, end_acceleration=None) -> Ends:
    """The end states of waypoints of `shape` ((W, dof) or (B, W, dof)), checked: shapes, finite values, speeds
    >= 0, and a velocity or a speed per end, not both; accelerations shaped as velocities."""
    shape = tuple(shape)
    given = (start_velocity, end_velocity, start_speed, end_speed, start_acceleration, end_acceleration)
    if any(v is not None for v in given) and len(shape) not in (2, 3):
        raise ValueError(f"waypoints: expected shape (W, dof) or (B, W, dof), got {shape}")
    if len(shape) not in (2, 3):
        return Ends()
    n = shape[0] if len(shape) == 3 else 1
    velocity = tuple(check_state(v, name, (n, shape[-1]), True)
                     for v, name in ((start_velocity, "start_velocity"), (end_velocity, "end_velocity")))
    speed = tuple(check_state(v, name, (n,), False) for v, name in ((start_speed, "start_speed"), (end_speed, "end_speed")))
    for v, sp, end in zip(velocity, speed, ("start", "end")):
        if v is not None and sp is not None:
            raise ValueError(f"{end}_velocity and {end}_speed: give one of them")
    acceleration = tuple(check_state(v, name, (n, shape[-1]), True) for v, name in
                         ((start_acceleration, "start_acceleration"), (end_acceleration, "end_acceleration")))
    return Ends(velocity, speed, acceleration)


def state_excess(batch, i: int, x, u, bounds, names, given=(True, True)):
    """Where path i's end state (x_e, u_e) at s = 0 and s = 1 (x, u: (2,), in seconds) is beyond a second-order
    limit itself, as a message, or None: its joint acceleration q'' x + q' u against the acceleration limits
    and, with a robot, its torque (`constraints.torque_quantity`, friction and the limit's speed slope included)
    against the torque limits, at the ends whose acceleration is `given`. A state beyond them is no start the
    rows can leave (nor an end they can reach): the node rows bound the first and last segments, whose
    acceleration may jump from the given one without jerk limits, not the given state itself. With a jerk
    limit, also a start that decelerates (an end that accelerates) faster than the jerk can turn before the
    speed reaches zero: the discrete rows would let a slow first segment absorb it (its dt/2 grows as the speed
    falls), where the motion itself would run the path backwards."""
    from . import constraints

    dof = batch.dq.shape[-1]
    pick = lambda v: np.broadcast_to(v, (len(batch.valid), dof))[i]
    for e, k in ((0, 0), (1, -1)):
        if not given[e]:
            continue
        state = {"acceleration": (batch.ddq[i, k] * x[e] + batch.dq[i, k] * u[e], np.zeros(dof))}
        if batch.dyn is not None and bounds.has("torque"):
            m, c, g = (d[i, k][None] for d in batch.dyn)
            tau = constraints.torque_quantity(m, c, g, batch.dq[i, k][None], batch.friction).at(
                np.array([x[e]]), np.array([u[e]]))[0]
            spread = np.zeros(dof) if bounds.slope is None else pick(bounds.slope) * np.abs(batch.dq[i, k]) * np.sqrt(x[e])
            state["torque"] = (tau, spread)
        if bounds.has("jerk") and u[e] * (1 - 2 * e) < 0:  # decelerating into the path, accelerating out of it
            # the path's jerk sdddot that turns u_e to 0 is bounded by |q'_j| sdddot within the jerk limit
            # (to first order: q' sdddot, the curvature's terms left out); until then the speed falls (at the
            # start; at the end it rose) by u_e^2 / (2 sdddot): more than sdot_e reverses the path
            # (sdddot > 0 at both: the acceleration rises out of u_e < 0 at the start and into u_e > 0 at the end)
            side = np.where(batch.dq[i, k] > 0, pick(bounds.upper["jerk"]), pick(-bounds.lower["jerk"]))
            with np.errstate(divide="ignore"):
                bounds_j = np.where(batch.dq[i, k] != 0, side / np.abs(batch.dq[i, k]), np.inf)
            jj = int(np.argmin(bounds_j))
            sdddot = bounds_j[jj]
            need = u[e] ** 2 / (2 * sdddot)
            if np.sqrt(x[e]) < need * (1 - 1e-9):
                end = ("start", "end")[e]
                return (f"the given {end}_acceleration (sddot {u[e]:.6g}) {'decelerates' if e == 0 else 'accelerates'} "
                        f"too hard for the {end}'s speed under the jerk limit of joint {names[jj]!r} at node "
                        f"{e * (len(batch.s) - 1)} (s = {e}): turning it within the jerk limit "
                        f"(sdddot <= {sdddot:.6g} along the path) takes sdot >= sddot^2 / (2 sdddot) = {need:.6g}, "
                        f"the {end} has sdot {np.sqrt(x[e]):.6g}; the path would be run backwards")
        for kind, (value, spread) in state.items():
            if not bounds.has(kind):
                continue
            lo, hi = pick(bounds.lower[kind]), pick(bounds.upper[kind])
            above, below = value + spread - hi, lo - (value - spread)
            scale = np.where(np.isfinite(hi), np.abs(hi), 0.0) + np.where(np.isfinite(lo), np.abs(lo), 0.0)
            over = np.maximum(above, below)
            if np.any(over > 1e-9 * scale):
                j = int(np.argmax(over - 1e-9 * scale))
                what = "joint acceleration" if kind == "acceleration" else "torque"
                lim = hi[j] if above[j] >= below[j] else lo[j]
                return (f"the given {('start', 'end')[e]}_acceleration's {what} {value[j]:.6g} at joint "
                        f"{names[j]!r} is beyond its {kind} limit {lim:.6g} at node {e * (len(batch.s) - 1)} "
                        f"(s = {e}): the "
                        f"{('start', 'end')[e]} state itself must lie within the {kind} limits")
    return None
