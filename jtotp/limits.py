"""Joint limits: the user-facing `Limits` pytree and its normalisation to (lower, upper) bounds."""

from __future__ import annotations

import dataclasses
from typing import Any, Optional

import jax
import numpy as np

JOINT_KINDS = ("velocity", "acceleration", "jerk", "torque", "torque_rate")
TOOL_KINDS = ("tool_speed", "tool_acceleration")  # of the robot's tool site: one norm, not one value per joint
KINDS = JOINT_KINDS + TOOL_KINDS
FIELDS = KINDS + ("torque_speed_slope",)  # the fields of `Limits`: the bounded kinds and the torque limit's slope
# time order p of each kind: in a time unit of tau seconds a bound scales by tau**p (torque counts as order 2,
# torque rate as 3: they are compared with m sddot + c sdot^2, whose units carry 1/s^2)
ORDER = {"velocity": 1, "acceleration": 2, "jerk": 3, "torque": 2, "torque_rate": 3, "tool_speed": 1,
         "tool_acceleration": 2}


def width(kind: str, dof: int) -> int:
    """Columns of a kind's bounds: one per joint, one for a tool kind (the norm)."""
    return 1 if kind in TOOL_KINDS else dof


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

    tool_speed (m/s) and tool_acceleration (m/s^2) bound the norm of the velocity and of the acceleration of the
    robot's tool site (`Robot.tool_site`; the bundled robot's is its flange): a positive scalar, or a (B,) array
    of one value per path.

    torque_speed_slope (N m s/rad, or N s/m for a slide joint) makes the torque limit fall with the joint's speed:
    |tau| may reach torque - k |qd| (upper tau <= upper - k |qd|, lower tau >= lower + k |qd|); k >= 0, a scalar,
    (dof,) or (B, dof). It needs a torque limit; 0 is no slope.
    """

    velocity: Any = None
    acceleration: Any = None
    jerk: Any = None
    torque: Any = None
    torque_rate: Any = None
    tool_speed: Any = None
    tool_acceleration: Any = None
    torque_speed_slope: Any = None

    def replace(self, **changes) -> "Limits":
        return dataclasses.replace(self, **changes)

    def path(self, i: int) -> "Limits":
        """Path i's limits: rows i of the per-path (B, dof) arrays, the other fields as they are."""
        def pick(kind, v):
            return v[i] if np.ndim(v) == (1 if kind in TOOL_KINDS else 2) else v

        return Limits(**{k: (None if v is None else tuple(pick(k, a) for a in v) if isinstance(v, tuple) else
                             pick(k, v)) for k, v in ((k, getattr(self, k)) for k in FIELDS)})

    def take(self, idx) -> "Limits":
        """Paths idx's limits (a shard of a batch): rows idx of the per-path arrays ((B, dof), or (B,) for a tool
        kind), the others as they are."""
        def field(kind, v):
            pick = lambda a: np.asarray(a)[idx] if np.ndim(a) == (1 if kind in TOOL_KINDS else 2) else a
            return None if v is None else tuple(pick(a) for a in v) if isinstance(v, tuple) else pick(v)

        return Limits(**{k: field(k, getattr(self, k)) for k in FIELDS})

    @property
    def per_path(self) -> bool:
        """Whether some field holds per-path arrays ((B, dof), or (B,) for a tool kind)."""
        per = lambda kind, a: np.ndim(a) == (1 if kind in TOOL_KINDS else 2)
        return any(per(k, a) for k in FIELDS if getattr(self, k) is not None
                   for a in (getattr(self, k) if isinstance(getattr(self, k), tuple) else (getattr(self, k),)))


@dataclasses.dataclass(frozen=True)
class Bounds:
    """Numeric (lower, upper) bounds per kind, each `(dof,)` float64 (or `(B, dof)`: per path; tool kinds (1,) or
    (B, 1)), +-inf where there is no limit; slope: the torque limit's speed slope k (dof,) or (B, dof), or None
    (no slope: none given, or all zero)."""

    lower: dict
    upper: dict
    slope: Any = None

    def has(self, kind: str) -> bool:
        return bool(np.any(np.isfinite(self.lower[kind])) or np.any(np.isfinite(self.upper[kind])))

    def scaled(self, tau: float) -> "Bounds":
        """The bounds in a time unit of `tau` seconds: a bound of time order p scales by tau**p (`ORDER`)."""
        f = {k: tau ** ORDER[k] for k in KINDS}
        # k |q'| sqrt(x) is compared with the torque (order 2) but carries one 1/s of its own: order 1
        return Bounds({k: v * f[k] for k, v in self.lower.items()}, {k: v * f[k] for k, v in self.upper.items()},
                      None if self.slope is None else self.slope * tau)

    def take(self, idx) -> "Bounds":
        """Paths idx's bounds, (len(idx), dof) each."""
        # (n, dof or 1); np.repeat, not np.broadcast_to (about 10 us per array under cProfile)
        pick = lambda v: v[idx] if v.ndim == 2 else np.repeat(v[None], len(idx), axis=0)
        return Bounds({k: pick(v) for k, v in self.lower.items()}, {k: pick(v) for k, v in self.upper.items()},
                      None if self.slope is None else pick(self.slope))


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
            lower[kind], upper[kind] = np.full(width(kind, dof), -np.inf), np.full(width(kind, dof), np.inf)
            continue
        if kind in TOOL_KINDS:
            arr = np.asarray(value, dtype=np.float64) if not isinstance(value, tuple) else None
            if arr is None or not (arr.ndim == 0 or (n_paths is not None and arr.shape == (n_paths,))):
                per_path = "" if n_paths is None else f" or a ({n_paths},) array of one per path"
                raise ValueError(f"limits.{kind}: the norm of the tool point's {kind[5:]} is bounded by a positive "
                                 f"scalar{per_path}, got {value!r}")
            if np.any(np.isnan(arr)) or np.any(arr <= 0):
                raise ValueError(f"limits.{kind} must be positive, got {arr.tolist()}; use None for 'no limit'")
            hi = arr.reshape(-1, 1) if arr.ndim else arr.reshape(1)
            lower[kind], upper[kind] = -hi, hi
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
    slope = None
    if limits.torque_speed_slope is not None:
        if isinstance(limits.torque_speed_slope, tuple):
            raise ValueError("limits.torque_speed_slope: one slope k >= 0 per joint (the limit falls by k |qd| on "
                             "both sides), not a (lower, upper) pair")
        slope = _side(limits.torque_speed_slope, dof, "torque_speed_slope", "", n_paths)
        if np.any(slope < 0) or not np.all(np.isfinite(slope)):
            raise ValueError(f"limits.torque_speed_slope must be finite and >= 0, got {slope.tolist()}")
        if np.any(slope > 0) and not np.any(np.isfinite(lower["torque"]) | np.isfinite(upper["torque"])):
            raise ValueError("limits.torque_speed_slope needs a torque limit (limits.torque, or the robot's own)")
        slope = slope if np.any(slope > 0) else None  # zero: the plain torque rows, bit for bit
    if any(v.ndim == 2 for v in list(lower.values()) + list(upper.values()) + ([slope] if slope is not None else [])):
        full = lambda k, v: np.broadcast_to(v, (n_paths, width(k, dof)))
        lower, upper = {k: full(k, v) for k, v in lower.items()}, {k: full(k, v) for k, v in upper.items()}
        slope = None if slope is None else full("torque", slope)
    return Bounds(lower, upper, slope)


def concatenate(parts: list, sizes: list, dof: int) -> Limits:
    """The limits of batches of `sizes` paths, one after another (the inverse of `Limits.take` over shards): a
    field equal in every part stays as it is; any other becomes per-path (B, dof) rows, as (lower, upper) where
    some part gives a pair or no limit."""
    out = {}
    for kind in FIELDS:
        per = 1 if kind in TOOL_KINDS else 2  # the rank of a per-path field

        def same(a, b):
            if a is None or b is None or isinstance(a, tuple) != isinstance(b, tuple):
                return a is None and b is None
            pairs = zip(a, b) if isinstance(a, tuple) else [(a, b)]
            return all(np.ndim(x) < per and np.ndim(y) < per and np.array_equal(x, y) for x, y in pairs)

        rows = lambda v, n: np.broadcast_to(np.asarray(v, np.float64), (n, dof)[:per])
        values = [getattr(p, kind) for p in parts]
        if kind == "torque_speed_slope" and not all(same(values[0], v) for v in values):
            values = [0.0 if v is None else v for v in values]  # no slope is slope 0 (never a pair)
        if all(same(values[0], v) for v in values):
            out[kind] = values[0]
        elif all(v is not None and not isinstance(v, tuple) for v in values):
            out[kind] = np.concatenate([rows(v, n) for v, n in zip(values, sizes)])
        else:
            pair = lambda v: (-np.inf, np.inf) if v is None else v if isinstance(v, tuple) else (-np.asarray(v), v)
            out[kind] = tuple(np.concatenate([rows(pair(v)[side], n) for v, n in zip(values, sizes)])
                              for side in (0, 1))
    return Limits(**out)
