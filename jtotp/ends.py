"""A path's start and end states: the user's `start_velocity` / `end_velocity` (joint velocities parallel to the
path's tangent) or `start_speed` / `end_speed` (joint speeds |qd| along it), checked once here for every entry
point (`retime`, `motion_time`, `jtotp.distributed`, the command line), and their x = sdot^2 at s = 0 and s = 1,
which the constraint rows start from (`constraints.batch_problems`'s `ends`, `sensitivity`'s Lagrangian).

A moving end needs HiGHS (`backend`). `Ends.take` slices per-path values with their paths (shards, groups)."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

ANGLE_TOL = 1e-6  # rad: how far a start or end velocity may point off the path's tangent
NAMES = ("start_velocity", "end_velocity", "start_speed", "end_speed")
BACKEND_NEEDED = "start_velocity / end_velocity need backend='highs' (or None)"


def _traced(value) -> bool:
    return any(isinstance(leaf, jax.core.Tracer) for leaf in jax.tree_util.tree_leaves(value))


def check_velocity(value, name: str, n: int, dof: int):
    """A start/end velocity as (n, dof) float64 (None: at rest): (dof,) or one row per path, finite."""
    if value is None:
        return None
    v = np.asarray(value, dtype=np.float64)
    if v.shape not in ((dof,), (n, dof)):
        raise ValueError(f"{name}: expected joint velocities of shape ({dof},) or ({n}, {dof}), got {v.shape}")
    if not np.all(np.isfinite(v)):
        raise ValueError(f"{name} contains NaN or inf")
    return np.broadcast_to(v, (n, dof))


def check_speed(value, name: str, batch: tuple):
    """A start/end joint speed broadcast to the paths' shape `batch` (None: at rest): a number or one per path,
    finite and >= 0. A traced value (`motion_time` differentiates in it) stays a JAX array and only its shape is
    checked; a concrete one is a numpy array (a Python number never enters a program through a jax operation)."""
    if value is None:
        return None
    batch = tuple(batch)
    traced = _traced(value)
    v = jnp.asarray(value, jnp.float64) if traced else np.asarray(value, np.float64)
    if v.shape not in ((), batch):
        raise ValueError(f"{name}: expected a joint speed [rad/s] or one per path {batch}, got shape {v.shape}")
    if not traced and not np.all(np.isfinite(v) & (v >= 0)):
        raise ValueError(f"{name} must be finite and >= 0 (a joint speed |qd| along the path), got {v.tolist()}")
    return (jnp if traced else np).broadcast_to(v, batch)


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
    (B,), or neither (None: at rest)."""

    velocity: tuple = (None, None)
    speed: tuple = (None, None)

    @property
    def given(self) -> bool:
        return any(v is not None for v in self.velocity + self.speed)

    @property
    def moving(self) -> bool:
        """Whether some path's end moves (a given zero is rest)."""
        return any(v is not None and np.any(v != 0) for v in self.velocity + self.speed)

    def kwargs(self) -> dict:
        """The given ones as `retime`'s keyword arguments."""
        values = dict(zip(NAMES, self.velocity + self.speed))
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


def check(shape, start_velocity=None, end_velocity=None, start_speed=None, end_speed=None) -> Ends:
    """The end states of waypoints of `shape` ((W, dof) or (B, W, dof)), checked: shapes, finite values, speeds
    >= 0, and a velocity or a speed per end, not both."""
    shape = tuple(shape)
    if any(v is not None for v in (start_velocity, end_velocity, start_speed, end_speed)) and len(shape) not in (2, 3):
        raise ValueError(f"waypoints: expected shape (W, dof) or (B, W, dof), got {shape}")
    if len(shape) not in (2, 3):
        return Ends()
    n = shape[0] if len(shape) == 3 else 1
    velocity = tuple(check_velocity(v, name, n, shape[-1])
                     for v, name in ((start_velocity, "start_velocity"), (end_velocity, "end_velocity")))
    speed = tuple(check_speed(v, name, (n,)) for v, name in ((start_speed, "start_speed"), (end_speed, "end_speed")))
    for v, sp, end in zip(velocity, speed, ("start", "end")):
        if v is not None and sp is not None:
            raise ValueError(f"{end}_velocity and {end}_speed: give one of them")
    return Ends(velocity, speed)


def backend(backend):
    """The backend for moving ends: HiGHS (also for None); the batched IPM is refused."""
    from .backend import HighsBackend

    if getattr(backend, "batched", False) or backend == "ipm":
        raise ValueError(BACKEND_NEEDED)
    return HighsBackend() if backend is None else backend
