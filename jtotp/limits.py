"""Joint limits: the user-facing `Limits` pytree and its normalisation to (lower, upper) bounds."""

from __future__ import annotations

import dataclasses
from typing import Any, Optional

import jax
import numpy as np

KINDS = ("velocity", "acceleration", "jerk", "torque", "torque_rate")


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Limits:
    """Joint limits along the path; every field is optional.

    Each field is `None` (no limit), a scalar or a `(dof,)` array or list (symmetric: |value| <= limit), or a
    `(lower, upper)` tuple of scalars or `(dof,)` arrays with lower < 0 < upper (asymmetric). Only a tuple is
    read as a pair, so `[1.0, 2.0]` is always two per-joint limits. For a batch of B paths, any of these arrays
    may be `(B, dof)`: one row of limits per path (`retime` only; `motion_time` takes per-path limits by
    `jax.vmap`). Units are the
    robot's joint units per second, per second squared and per second cubed (torque: N m or N; torque rate:
    per second). Fields that hold arrays are pytree leaves, so a `Limits` can be differentiated.
    """

    velocity: Any = None
    acceleration: Any = None
    jerk: Any = None
    torque: Any = None
    torque_rate: Any = None

    def replace(self, **changes) -> "Limits":
        return dataclasses.replace(self, **changes)

    def path(self, i: int) -> "Limits":
        """Path i's limits: rows i of the per-path (B, dof) arrays, the other fields as they are."""
        pick = lambda v: v[i] if np.ndim(v) == 2 else v
        return Limits(**{k: (None if v is None else tuple(pick(a) for a in v) if isinstance(v, tuple) else pick(v))
                         for k, v in ((k, getattr(self, k)) for k in KINDS)})

    def take(self, idx) -> "Limits":
        """Paths idx's limits (a shard of a batch): rows idx of the per-path (B, dof) arrays, the others as they are."""
        pick = lambda v: np.asarray(v)[idx] if np.ndim(v) == 2 else v
        return Limits(**{k: (None if v is None else tuple(pick(a) for a in v) if isinstance(v, tuple) else pick(v))
                         for k, v in ((k, getattr(self, k)) for k in KINDS)})

    @property
    def per_path(self) -> bool:
        """Whether some field holds per-path (B, dof) arrays."""
        fields = [getattr(self, k) for k in KINDS]
        return any(np.ndim(a) == 2 for v in fields if v is not None for a in (v if isinstance(v, tuple) else (v,)))


@dataclasses.dataclass(frozen=True)
class Bounds:
    """Numeric (lower, upper) bounds per kind, each `(dof,)` float64 (or `(B, dof)`: per path), +-inf where there
    is no limit."""

    lower: dict
    upper: dict

    def has(self, kind: str) -> bool:
        return bool(np.any(np.isfinite(self.lower[kind])) or np.any(np.isfinite(self.upper[kind])))

    def scaled(self, tau: float) -> "Bounds":
        """The bounds in a time unit of `tau` seconds: a bound of time order p scales by tau**p (torque counts as
        order 2, torque rate as 3: they are compared with m sddot + c sdot^2, whose units carry 1/s^2)."""
        order = {"velocity": 1, "acceleration": 2, "jerk": 3, "torque": 2, "torque_rate": 3}
        f = {k: tau ** order[k] for k in KINDS}
        return Bounds({k: v * f[k] for k, v in self.lower.items()}, {k: v * f[k] for k, v in self.upper.items()})

    def take(self, idx) -> "Bounds":
        """Paths idx's bounds, (len(idx), dof) each."""
        pick = lambda v: v[idx] if v.ndim == 2 else np.broadcast_to(v, (len(idx),) + v.shape)
        return Bounds({k: pick(v) for k, v in self.lower.items()}, {k: pick(v) for k, v in self.upper.items()})


def _side(value, dof: int, name: str, side: str, n_paths: int | None) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim == 0:
        arr = np.full(dof, float(arr))
    if arr.shape != (dof,) and (n_paths is None or arr.shape != (n_paths, dof)):
        per_path = "" if n_paths is None else f", or ({n_paths}, {dof}) for one row per path"
        raise ValueError(
            f"limits.{name}{side}: expected a scalar or an array of shape ({dof},) for a {dof}-joint path"
            f"{per_path}, got shape {arr.shape}"
        )
    if np.any(np.isnan(arr)):
        raise ValueError(f"limits.{name}{side} contains NaN: {arr.tolist()}; use None for 'no limit'")
    return arr


def normalise(limits: Limits, dof: int, n_paths: int | None = None) -> Bounds:
    """Checks `limits` against `dof` joints and returns numeric bounds (raises ValueError on bad values).
    With `n_paths`, (n_paths, dof) arrays are per-path limits, and any such field makes every bound (B, dof)."""
    if not isinstance(limits, Limits):
        raise ValueError(f"limits: expected a jtotp.Limits, got {type(limits).__name__}")
    lower, upper = {}, {}
    for kind in KINDS:
        value: Optional[Any] = getattr(limits, kind)
        if value is None:
            lower[kind], upper[kind] = np.full(dof, -np.inf), np.full(dof, np.inf)
            continue
        if isinstance(value, tuple):
            if len(value) != 2:
                raise ValueError(f"limits.{kind}: a tuple means (lower, upper), got {len(value)} items")
            lo, hi = (_side(value[0], dof, kind, "[0] (lower)", n_paths),
                      _side(value[1], dof, kind, "[1] (upper)", n_paths))
            if np.any(lo >= 0) or np.any(hi <= 0):
                raise ValueError(
                    f"limits.{kind}: a (lower, upper) pair needs lower < 0 < upper for every joint, "
                    f"got lower={lo.tolist()}, upper={hi.tolist()}"
                )
        else:
            hi = _side(value, dof, kind, "", n_paths)
            if np.any(hi <= 0):
                raise ValueError(
                    f"limits.{kind} must be positive (|value| <= limit), got {hi.tolist()}; "
                    "use None for 'no limit' or a (lower, upper) pair for asymmetric limits"
                )
            lo = -hi
        lower[kind], upper[kind] = lo, hi
    if any(v.ndim == 2 for v in list(lower.values()) + list(upper.values())):
        full = lambda v: np.broadcast_to(v, (n_paths, dof))
        lower, upper = {k: full(v) for k, v in lower.items()}, {k: full(v) for k, v in upper.items()}
    return Bounds(lower, upper)


def concatenate(parts: list, sizes: list, dof: int) -> Limits:
    """The limits of batches of `sizes` paths, one after another (the inverse of `Limits.take` over shards): a
    field equal in every part stays as it is; any other becomes per-path (B, dof) rows, as (lower, upper) where
    some part gives a pair or no limit."""
    def same(a, b):
        if a is None or b is None or isinstance(a, tuple) != isinstance(b, tuple):
            return a is None and b is None
        pairs = zip(a, b) if isinstance(a, tuple) else [(a, b)]
        return all(np.ndim(x) < 2 and np.ndim(y) < 2 and np.array_equal(x, y) for x, y in pairs)

    rows = lambda v, n: np.broadcast_to(np.asarray(v, np.float64), (n, dof))
    out = {}
    for kind in KINDS:
        values = [getattr(p, kind) for p in parts]
        if all(same(values[0], v) for v in values):
            out[kind] = values[0]
        elif all(v is not None and not isinstance(v, tuple) for v in values):
            out[kind] = np.concatenate([rows(v, n) for v, n in zip(values, sizes)])
        else:
            pair = lambda v: (-np.inf, np.inf) if v is None else v if isinstance(v, tuple) else (-np.asarray(v), v)
            out[kind] = tuple(np.concatenate([rows(pair(v)[side], n) for v, n in zip(values, sizes)])
                              for side in (0, 1))
    return Limits(**out)
