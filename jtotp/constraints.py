"""Every constraint family of the discretised problem, defined once, for numpy or jax arrays (any leading batch axes).

On the grid s_0..s_N the variables are x_k = sdot_k^2 (x_0 = x_N = 0), with Delta_k = s_{k+1} - s_k,
u_k = (x_{k+1} - x_k) / (2 Delta_k) and dt_k = 2 Delta_k / (sqrt x_k + sqrt x_{k+1}). A quantity along the path is
affine in (x, u) at each node (`Affine`): Q_k = second_k x_k + first_k u + rest_k, two-valued at a node: Q_k^+ with
the next segment's u_k (the end node: u_{N-1}), Q_k^- with the previous one's u_{k-1}. Two quantities are bounded:
the joint acceleration qdd = q'' x + q' u (rest 0) and, with a robot, the torque tau = c x + m u + g (m = M q',
c = M q'' + C(q, q') q', g gravity) plus the joints' friction b q' sqrt(x) + f_c sign(q') (`torque_quantity`; the
torque-rate families bound the rigid-body part, "rigid_torque"), its limit lowered by the slope k |q'| sqrt(x)
(`Second.root`: the sqrt terms, exact where concave on their bounded side, else a chord), and, with the robot's
tool site, the tool point's velocity v sdot and
acceleration a x + v u (v = J q', a = J q'' + (dJ/dq q') q'; `tool_quantities`). The families, each a value
within its limit's signed (lower, upper):

    velocity             q'_k sdot_k, every node                                 exact cap on x_k
    tool_speed           |v_k| sdot_k, every node (the row |v_k|^2 x_k <= v^2)   exact cap on x_k
    acceleration, torque Q_k^+, every node                                       rows on (x_k, x_{k+1})
    *_left (node rows)   Q_k^-, k = 1..N (the far end of segment k-1)            rows on (x_{k-1}, x_k)
    tool_acceleration    d_i . (a_k x_k + v_k u) / RHO, every node, 13 d_i      rows on (x_k, x_{k+1})
    jerk, torque_rate    (Q_{k+1}^+ - Q_k^+) / h_k, k = 0..N-2                   rows on (x_k, x_{k+1}, x_{k+2})
    *_left (step rows)   (Q_{k+2}^- - Q_{k+1}^-) / h_k, k = 0..N-2               within h_k (lower, upper)
    *_ramps              (Q_0^+ - E_0) / (dt_0 / 2) from the start,             exact bounds on x_1, x_{N-1}
                         (E_k - Q_k^+) / (dt_{N-1} / 2), k = N-1, N, to the end

with h_k = (dt_k + dt_{k+1}) / 2 and E_k the quantity at the end's state, its x fixed and its u the end's given
path acceleration u_e (`Problem.accel`; by default 0: at rest rest_k, and a moving end's acceleration the path's at
constant speed, q'' x). Every ramp is (value after - value before)
/ its duration. At rest a ramp caps its node's x; next to a moving end it also bounds it from below (the speed
cannot leave the end's faster than the jerk allows: `ramp_interval`, `Problem.x_floor`). The `_left` node rows
come with jerk_sides="both", as the `_left` step rows do: u is constant on a segment, so its acceleration runs
from Q_k^+ to Q_{k+1}^-, and with them both ends of every segment are bounded. `problem` builds the
rows of a set of families (`families` says which); HiGHS (`slp`) and the interior-point backend (`ipm.pack`)
consume them, `values` gives the same quantities at a profile for the results, and `lagrangian` is the sum of
multipliers times the same rows, whose derivative is the gradient (`sensitivity`).
"""

from __future__ import annotations

import dataclasses
import functools
import itertools

import numpy as np

from . import timing
from ._array import put, safe, xp_of
from .limits import KINDS, TOOL_KINDS, Limits, width
from .samples import Samples

# name -> (limit kind, quantity, form); the order is the order of the families in a Problem
FAMILIES = {
    "velocity": ("velocity", "path", "speed"),
    "tool_speed": ("tool_speed", "tool_speed", "square"),
    "acceleration": ("acceleration", "path", "node"),
    "acceleration_left": ("acceleration", "path", "node_left"),
    "tool_acceleration": ("tool_acceleration", "tool_acceleration", "node"),
    "tool_acceleration_left": ("tool_acceleration", "tool_acceleration", "node_left"),
    "jerk": ("jerk", "path", "step"),
    "jerk_left": ("jerk", "path", "step_left"),
    "jerk_ramps": ("jerk", "path", "ramps"),
    "torque": ("torque", "torque", "node"),
    "torque_left": ("torque", "torque", "node_left"),
    "torque_rate": ("torque_rate", "rigid_torque", "step"),
    "torque_rate_left": ("torque_rate", "rigid_torque", "step_left"),
    "torque_rate_ramps": ("torque_rate", "rigid_torque", "ramps"),
}
JERK_SIDES = ("forward", "both")
# the node a form's row k belongs to is k + ROW_NODE[form]: a step row is centred at k + 1, a far-end row is Q_{k+1}^-
ROW_NODE = {"node": 0, "node_left": 1, "step": 1, "step_left": 1}
# A moving end's x within this of its velocity cap is taken at the cap: a segment joined at a node where the whole
# runs at its velocity limit gets the cap itself, rounded (1 ulp above it was INFEASIBLE, "faster than ... allows").
END_RTOL = 1e-9
# Under third-order limits the time law (`trajectory.py`) ramps the acceleration from and to the ends' over dt/2
# and holds the level (4 u - u_e) / 3 for the other half, which gains the segment's speed u dt. The rows with
# jerk_sides="both" (the trajectory's) bound that level in the end segments; the paper's ("forward") bound u, and
# their samples there exceed the acceleration limit by up to a third.
END_LEVEL = 4.0 / 3.0


def level_steps(delta, levelled: bool):
    """The steps (N,) that turn (x_{k+1} - x_k) / (2 step_k) into the sddot that the time law holds on segment k:
    delta itself, or with `levelled` (third-order limits with jerk_sides="both") the end segments' divided by
    END_LEVEL, whose level is then END_LEVEL u (less the ends' given accelerations' share, `level_rests`)."""
    if not levelled:
        return delta
    xp = xp_of(delta)
    scale = put(put(xp.ones(delta.shape), 0, 1 / END_LEVEL), -1, 1 / END_LEVEL)
    return delta * scale


def level_rests(q: "Affine", accel, levelled: bool):
    """The rests (..., N+1, dof) of the forward side Q_k^+ and of the backward side Q_k^- of q: q.rest, except
    that with `levelled` and the ends' given path accelerations u_e (accel (..., 2)) the sides that hold an end
    segment's level (4 u - u_e) / 3 (forward: nodes 0, N-1, N; backward: nodes 1, N) carry its term -first u_e / 3."""
    if not levelled or accel is None:
        return q.rest, q.rest
    xp = xp_of(q.first, accel)
    n1 = q.first.shape[-2]
    node = np.arange(n1)[:, None]
    share = lambda start, end: (xp.where(start, accel[..., 0, None, None], 0.0) +
                                xp.where(end, accel[..., 1, None, None], 0.0))
    c = (END_LEVEL - 1) * q.first
    return (q.rest - c * share(node == 0, node >= n1 - 2), q.rest - c * share(node == 1, node == n1 - 1))


def families(kinds, jerk_sides: str = "forward", boundary_jerk: bool = True) -> tuple:
    """The family names (in FAMILIES order) for the limited `kinds`: `_left` with jerk_sides="both", the jerk
    ramps with `boundary_jerk` (the torque-rate ramps always: the torque leaves and returns to the holding torque)."""
    def wanted(name, kind, form):
        return kind in kinds and (form not in ("step_left", "node_left") or jerk_sides == "both") and (
            name != "jerk_ramps" or boundary_jerk)
    return tuple(name for name, (kind, _, form) in FAMILIES.items() if wanted(name, kind, form))


def multiplier_shapes(names, n1: int, dof: int, moving: bool = False) -> dict:
    """Shapes of the KKT multipliers per row family (an (upper, lower) pair first), of the caps' ("cap") and,
    with moving ends, of the floors' ("floor", `Problem.x_floor`)."""
    rows = {"node": n1, "node_left": n1, "step": n1 - 2, "step_left": n1 - 2}
    cols = lambda name: len(_directions()[0]) if FAMILIES[name][0] == "tool_acceleration" else dof
    out = {"cap": (n1,), **({"floor": (n1,)} if moving else {})}
    out.update({name: (2, rows[FAMILIES[name][2]], cols(name)) for name in names if FAMILIES[name][2] in rows})
    return out


@functools.lru_cache(maxsize=1)
def _directions():
    """The 13 unit directions d_i of the polytope {a : |d_i . a| <= RHO} inside the unit ball (the cube's faces,
    edges and vertices: every nonzero {-1, 0, 1}^3 up to sign) and RHO, 1 / the largest norm of its vertices
    (each the intersection of three of its planes), so that the polytope is the largest of these directions
    inside the ball: an inner approximation of |a| <= 1 that keeps every row linear, exact along the d_i and
    at most 1 - RHO (11%) conservative between them."""
    d = np.array([v for v in itertools.product((-1, 0, 1), repeat=3) if v > tuple(-c for c in v)], np.float64)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    planes = np.concatenate([d, -d])
    triples = np.array(list(itertools.combinations(range(len(planes)), 3)))
    a = planes[triples]  # (T, 3, 3)
    ok = np.abs(np.linalg.det(a)) > 1e-9
    vert = np.linalg.solve(a[ok], np.ones((ok.sum(), 3, 1)))[..., 0]
    vert = vert[np.all(vert @ planes.T <= 1 + 1e-9, axis=1)]
    return d, 1.0 / np.max(np.linalg.norm(vert, axis=1))


def tool_quantities(v, a) -> dict:
    """The tool families' quantities from the tool site's v = J q' and a = J q'' + (dJ/dq q') q' (..., N+1, 3):
    "tool_speed" with first = |v|^2 (..., N+1, 1) (its row |v|^2 x <= v_max^2 is linear in x), and
    "tool_acceleration" the acceleration a x + v u along the 13 directions of `_directions`, divided by RHO, so
    that bounds of +-a_max on each keep |acceleration| <= a_max (..., N+1, 13)."""
    xp = xp_of(v, a)
    d, rho = _directions()
    zero = xp.zeros_like(v[..., :1])
    along = lambda w: w @ xp.asarray(d.T / rho)
    return {"tool_speed": Affine(xp.sum(v * v, axis=-1, keepdims=True), zero, zero),
            "tool_acceleration": Affine(along(v), along(a), xp.zeros_like(along(v)))}


def torque_quantity(m, c, g, dq, friction=None) -> "Affine":
    """The torque the motor gives, tau = m u + c x + g + b q' sqrt(x) + f_c sign(q') (`Affine` with a root term),
    from the rigid-body coefficients (..., N+1, dof) and the joints' friction (damping b, frictionloss f_c), each
    (dof,), or None. qd = q' sdot with sdot >= 0, so sign(qd) = sign(q'): the Coulomb term is known from the path.
    At q' = 0 it is 0: a joint at rest along the path is held by its static friction (any motor torque within
    f_c of the rigid-body one holds it, that one included); where q' changes sign the true torque jumps by 2 f_c
    between the nodes, where only the dense samples see it (as they see everything between nodes)."""
    if friction is None:
        return Affine(m, c, g)
    xp = xp_of(m, dq)
    damping, coulomb = (np.asarray(v, np.float64) for v in friction)
    rest = g + coulomb * xp.sign(dq) if np.any(coulomb != 0) else g
    return Affine(m, c, rest, damping * dq if np.any(damping != 0) else None)


def dynamic_quantities(m, c, g, dq, friction=None) -> dict:
    """{"torque": the motor's torque with friction (`torque_quantity`), "rigid_torque": m u + c x + g}: the
    torque-rate families bound the rigid-body torque's rate (friction's Coulomb term jumps at a reversal: its
    rate is unbounded under any timing)."""
    return {"torque": torque_quantity(m, c, g, dq, friction), "rigid_torque": Affine(m, c, g)}


@dataclasses.dataclass(frozen=True)
class Affine:
    """A quantity at the nodes, affine in (x, u) but for a term in the speed: Q_k = second_k x_k + first_k u +
    rest_k + root_k sqrt(x_k); each (..., N+1, dof); root None: no such term (joint damping makes one)."""

    first: object
    second: object
    rest: object
    root: object = None

    def scaled(self, tau):
        """The quantity (of time order 2) times tau^2, in a time unit of tau seconds (tau broadcast against the
        arrays): x and u scale by tau^2, so the rest scales by tau^2 and the root term's coefficient by tau."""
        return Affine(self.first, self.second, self.rest * tau ** 2, None if self.root is None else self.root * tau)

    def at(self, x, u):
        """Q at states x = sdot^2 and u = sddot (M,): (M, dof)."""
        xp = xp_of(x, self.first)
        out = self.first * u[..., None] + self.second * x[..., None] + self.rest
        return out if self.root is None else out + self.root * xp.sqrt(x)[..., None]

    def forward(self, delta):
        """Q_k^+ - rest_k = own_k x_k + next_k x_{k+1} (k < N) and, at node N, own_N x_N + next_N x_{N-1}:
        (own, next), each (..., N+1, dof)."""
        xp = xp_of(self.first, self.second)
        half = self.first / (2 * xp.concatenate([delta, delta[-1:]]))[:, None]
        own = xp.concatenate([self.second[..., :-1, :] - half[..., :-1, :],
                              self.second[..., -1:, :] + half[..., -1:, :]], axis=-2)
        nxt = xp.concatenate([half[..., :-1, :], -half[..., -1:, :]], axis=-2)
        return own, nxt

    def backward(self, delta):
        """Q_k^- - rest_k = own_k x_k + prev_k x_{k-1}, k = 1..N: (own, prev), each (..., N, dof)."""
        half = self.first[..., 1:, :] / (2 * delta)[:, None]
        return self.second[..., 1:, :] + half, -half


def _next(x):
    """x_{k+1} for every row k, node N's being x_{N-1} (as `Second.other` multiplies it): (..., N+1)."""
    xp = xp_of(x)
    return xp.concatenate([x[..., 1:], x[..., -2:-1]], axis=-1)


@dataclasses.dataclass(frozen=True)
class Second:
    """Rows lower_k <= self_k x_k + other_k x_{k+1} <= upper_k (node N: other_N multiplies x_{N-1}): (..., N+1, J);
    the quantity's rest value is moved into the bounds.

    root: None, or the coefficients (upper, lower) of sqrt(x_r) in the upper and the lower row, each like self_,
    at the row's node r (x_k, or with at=1 x_{k+1}): the torque's damping b q' and the limit's slope +-k |q'|.
    Such a side is a row of its own (`sides`); a term concave where it is bounded (a >= 0 in an upper row, a <= 0
    in a lower one) is the true term, linearised by its tangent (`linear`); one convex there is its chord over
    [0, cap_r] (cap: the problem's x_cap, set by `problem`): a linear term on the safe side of it."""

    self_: object
    other: object
    lower: object
    upper: object
    joints: object = None  # the path's joint index of each column (J,)
    name: str = ""
    root: tuple | None = None
    at: int = 0
    cap: object = None

    def values(self, x):
        """The linear part of the row values (..., N+1, J) at x (..., N+1) (all of it without a root term)."""
        return self.self_ * x[..., None] + self.other * _next(x)[..., None]

    def _node(self, v):
        """v (..., N+1) at each row's root node, (..., N+1, 1)."""
        return (v if self.at == 0 else _next(v))[..., None]

    def _chord(self, a):
        """The chord's slope of a sqrt(x) over [0, cap] at each row's node (0 where cap is infinite: no term)."""
        xp = xp_of(a)
        cap = self._node(self.cap)
        finite = xp.isfinite(cap) & (cap > 0)
        return xp.where(finite, a / xp.sqrt(xp.where(finite, cap, 1.0)), 0.0)

    def sides(self, x):
        """The (upper, lower) rows' values at x (..., N+1), each (..., N+1, J): the linear part plus each side's
        root term (the true a sqrt(x_r) where it is concave on its bounded side, else its chord)."""
        value = self.values(x)
        if self.root is None:
            return value, value
        xp = xp_of(x, self.self_)
        xr = self._node(x)
        term = lambda a, sign: xp.where(sign * a >= 0, a * xp.sqrt(xr), self._chord(a) * xr)
        return value + term(self.root[0], 1.0), value + term(self.root[1], -1.0)

    def linear(self, xbar, floor) -> tuple:
        """The rows linearised at the profile xbar (..., N+1), as two one-sided root-free families (upper, lower),
        each at least as tight as `sides` on 0 <= x <= cap: a concave term by its tangent at max(xbar_r,
        floor_r), which lies above a concave function everywhere (floor > 0 keeps its slope finite near rest; at
        xbar_r >= floor_r it is exact there), a convex one by its chord (as in `sides`). A node with floor 0
        is fixed (an end): its term is its value at xbar, exactly."""
        xp = xp_of(xbar, self.self_)
        xr, fixed = self._node(xbar), self._node(floor) <= 0
        pt = xp.maximum(xr, self._node(floor))
        root_pt = xp.sqrt(xp.where(pt > 0, pt, 1.0))
        out = []
        for a, sign in zip(self.root, (1.0, -1.0)):
            concave = sign * a >= 0
            slope = xp.where(concave, a / (2 * root_pt), self._chord(a))
            const = xp.where(concave, a * root_pt / 2, 0.0)
            slope, const = xp.where(fixed, 0.0, slope), xp.where(fixed, (self.sides(xbar)[0 if sign > 0 else 1]
                                                                          - self.values(xbar)), const)
            own, nxt = (self.self_ + slope, self.other) if self.at == 0 else (self.self_, self.other + slope)
            none = xp.full_like(own, xp.inf)
            bounds = ((-none, self.upper - const) if sign > 0 else (self.lower - const, none))
            out.append(Second(own, nxt, *(xp.broadcast_to(b, own.shape) for b in bounds), self.joints, self.name))
        return tuple(out)

    def take(self, k: int) -> "Second":
        root = None if self.root is None else tuple(r[k] for r in self.root)
        return Second(self.self_[k], self.other[k], self.lower[k], self.upper[k], self.joints, self.name, root,
                      self.at, None if self.cap is None else self.cap[k])


@dataclasses.dataclass(frozen=True)
class Third:
    """Rows lower_k h_k <= coef_k . (x_k, x_{k+1}, x_{k+2}) + offset_k <= upper_k h_k, k = 0..N-2: coef (..., N-1, 3,
    J), offset, lower, upper (..., N-1, J)."""

    coef: object
    offset: object
    lower: object
    upper: object
    joints: object = None
    name: str = ""

    def values(self, x):
        """coef . x + offset (..., N-1, J) at x (..., N+1)."""
        xp = xp_of(x, self.coef)
        x3 = xp.stack([x[..., :-2], x[..., 1:-1], x[..., 2:]], axis=-1)  # (..., N-1, 3)
        return xp.sum(self.coef * x3[..., None], axis=-2) + self.offset

    def take(self, k: int) -> "Third":
        return Third(self.coef[k], self.offset[k], self.lower[k], self.upper[k], self.joints, self.name)


@dataclasses.dataclass(frozen=True)
class Problem:
    """One path's rows (or a batch's: arrays lead with the path axis, except the shared delta; `take(k)` is path k's):
    grid steps delta (N,), exact caps on x (..., N+1) (velocity and ramps), node rows `second` and step rows `third`
    (only the joints that have limits, unless built with select=False); ends (..., 2): the fixed x_0, x_N of a
    path that starts or ends moving (None: both at rest); x_floor (..., N+1): exact lower bounds on x (the ramps
    next to a moving end: the speed cannot fall faster than the jerk allows), or None (0); accel (..., 2): the
    ends' given path accelerations u_0, u_N (sddot, from which the ramps run), or None (0)."""

    delta: object
    x_cap: object
    second: tuple
    third: tuple
    ends: object = None
    x_floor: object = None
    accel: object = None

    @property
    def n(self) -> int:
        return len(self.delta)

    def take(self, k: int) -> "Problem":
        return Problem(delta=self.delta, x_cap=self.x_cap[k], second=tuple(f.take(k) for f in self.second),
                       third=tuple(f.take(k) for f in self.third), ends=None if self.ends is None else self.ends[k],
                       x_floor=None if self.x_floor is None else self.x_floor[k],
                       accel=None if self.accel is None else self.accel[k])


def power_cap(coef, lower, upper, power):
    """Largest x >= 0 with lower <= coef * x**power <= upper (lower < 0 < upper); min over joints (last axis)."""
    xp = xp_of(coef, lower, upper)
    # an infinite bound is no cap: kept out of the quotients, whose derivatives (0 x inf) were NaN in a gradient
    pos, neg = (coef > 0) & xp.isfinite(upper), (coef < 0) & xp.isfinite(lower)
    bound = xp.where(pos, xp.where(pos, upper, 1.0) / xp.where(pos, coef, 1.0),
                     xp.where(neg, xp.where(neg, lower, -1.0) / xp.where(neg, coef, -1.0), xp.inf))
    finite = xp.isfinite(bound)  # keep inf out of the power, so that derivatives stay finite
    return xp.min(xp.where(finite, xp.where(finite, bound, 1.0) ** (1.0 / power), xp.inf), axis=-1)


def ramp_terms(q: Affine, delta, steps=None):
    """The ramps as c x^(3/2) (x_0 = x_N = 0, so dt_0 / 2 = Delta_0 / sqrt x_1 and dt_{N-1} / 2 = Delta_{N-1} /
    sqrt x_{N-1}): c (..., dof) at the start on x_1, (..., 2, dof) at the end on x_{N-1} (nodes N-1 and N).
    `steps`: the end segments' levels (`level_steps`; default delta: u itself)."""
    xp = xp_of(q.first, q.second)
    own, nxt = q.forward(delta if steps is None else steps)
    start = nxt[..., 0, :] / delta[0]  # Q_0^+ - rest_0 = next_0 x_1
    end = -xp.stack([own[..., -2, :], nxt[..., -1, :]], axis=-2) / delta[-1]  # rest - Q^+ at nodes N-1, N
    return start, end


def _ramp_root(fixed, target, iterations: int = 60, root=None):
    """The y >= 0 with (y^2 - a)(y + y0) = target on the cubic's rising branch,
    y0 = sqrt(fixed), a = `root` (default: fixed, where the cubic is (y - y0)(y + y0)^2): above sqrt(a) for
    target >= 0, below it for target <= 0, down to the cubic's minimum (`ramp_interval`). Convex and rising
    there, so Newton's steps from the right (sqrt(max(a, 0)) + cbrt(target), or sqrt(max(a, 0))) fall
    monotonically onto the root. Traced (jax), the steps run in a loop without derivatives and one more step
    carries them (the implicit function's: exact at the root)."""
    xp = xp_of(fixed, target)
    y0 = xp.sqrt(fixed)
    a = fixed if root is None else root
    cubic = lambda y, y0, a: (y * y - a) * (y + y0)
    rises = lambda y, y0, a: 3 * y * y + 2 * y0 * y - a

    def step(y, y0, a, target):
        slope = rises(y, y0, a)
        return xp.where(slope > 0, y - (cubic(y, y0, a) - target) / xp.where(slope > 0, slope, 1.0), y)

    if xp is np:
        top = y0 if root is None else np.sqrt(np.maximum(a, 0.0))
        y = np.where(target > 0, top + np.cbrt(np.where(target > 0, target, 1.0)), top)
        for _ in range(iterations):
            y = step(y, y0, a, target)
        return y
    import jax

    c0, ct, ca = jax.lax.stop_gradient(y0), jax.lax.stop_gradient(target), jax.lax.stop_gradient(a)
    top = c0 if root is None else xp.sqrt(xp.maximum(ca, 0.0))
    start = xp.where(ct > 0, top + xp.cbrt(xp.where(ct > 0, ct, 1.0)), top)  # (cbrt' is inf at 0)
    y = jax.lax.fori_loop(0, iterations, lambda _, y: step(y, c0, ca, ct), start)
    return step(jax.lax.stop_gradient(y), y0, a, target)


def ramp_interval(coef, lower, upper, fixed, offset=None):
    """The x of the node next to an end with lower <= (coef (x - e) + offset)(sqrt x + sqrt e) <= upper (lower < 0
    < upper) for every joint (last axis), e = `fixed` (...,) the end's x: (floor, cap), an interval (the ramp
    from the end's acceleration to the first segment's, over dt/2). `offset` (like coef, default 0) is the
    end's own path acceleration u_e's term (`problem`): the cubic's root in x moves from e to a = e - offset /
    coef (at the start x_1 = e + 2 Delta_0 u_e, the first segment's u equal to u_e).

    At rest without an offset (e = 0) it is [0, power_cap(coef, lower, upper, 1.5)]. Else, in y = sqrt x, y0 =
    sqrt e, the cubic f(y) = (y^2 - a)(y + y0) (coef f within the bounds) falls on [0, y*] (y* = (sqrt(y0^2 + 3a)
    - y0) / 3 for a > 0, else 0) to f(y*) and rises after it, through 0 at sqrt(a) (a > 0) or from f(0) = -a y0
    > 0 (a < 0). Its bound from above (>= 0) gives the cap on the rising branch; its bound from below (<= 0) the
    floor there, or 0 where it lies below f(y*) (for a = e: -32/27 y0^3, at y0 / 3). The part of the falling
    branch above a floor > 0 is left out (an interval inside the rows: safe). Where f(y*) exceeds the bound from
    above (a < 0: an end decelerating faster than the first segment can) no x holds: the floor is inf. A joint
    with coef 0 bounds only offset (sqrt x + sqrt e) (a cap where offset != 0)."""
    xp = xp_of(coef, lower, upper, fixed)
    off = xp.zeros_like(coef) if offset is None else offset
    rest = (fixed[..., None] <= 0) & (off == 0)  # at rest: the cap of c x^(3/2); the cubic's roots only where it
    e = xp.where(rest, 1.0, fixed[..., None])  # moves (their derivatives in e are infinite at 0: kept out of
    pos, neg = coef > 0, coef < 0  # the gradient)
    safe_coef = xp.where(pos | neg, coef, 1.0)
    rise = xp.where(pos, upper / safe_coef, xp.where(neg, lower / safe_coef, xp.inf))  # bound of the cubic, >= 0
    fall = xp.where(pos, lower / safe_coef, xp.where(neg, upper / safe_coef, -xp.inf))  # <= 0
    finite = xp.isfinite(rise)
    still = xp.where(finite, xp.where(finite, rise, 1.0) ** (2.0 / 3.0), xp.inf)
    if offset is None:  # the cubic (y - y0)(y + y0)^2 (a = e): the form that `motion_time` differentiates
        hi = xp.where(rest, still, xp.where(finite, _ramp_root(e, xp.where(finite, rise, 0.0)) ** 2, xp.inf))
        deep = rest | (fall <= -32.0 / 27.0 * e ** 1.5)
        lo = xp.where(deep, 0.0, _ramp_root(e, xp.where(deep, 0.0, fall)) ** 2)
        return xp.max(lo, axis=-1), xp.min(hi, axis=-1)
    a = xp.where(pos | neg, e - off / safe_coef, 0.0)
    y0 = xp.sqrt(e)
    ystar = xp.where(a > 0, (xp.sqrt(y0 * y0 + 3 * xp.maximum(a, 0.0)) - y0) / 3, 0.0)
    bottom = (ystar * ystar - a) * (ystar + y0)  # the cubic's least value on y >= 0
    empty = ~rest & (rise < bottom)
    ok = finite & ~empty
    hi = xp.where(rest, still, xp.where(ok, _ramp_root(e, xp.where(ok, rise, 0.0), root=a) ** 2, xp.inf))
    deep = rest | (fall <= bottom)
    lo = xp.where(deep, 0.0, _ramp_root(e, xp.where(deep, 0.0, fall), root=a) ** 2)
    # coef 0: offset (y + y0) within the bounds, a cap on y where offset != 0 (none below, y + y0 >= 0)
    flat = ~(pos | neg) & (off != 0)
    reach = xp.where(off > 0, upper / xp.where(off > 0, off, 1.0), lower / xp.where(off < 0, off, -1.0)) - y0
    hi = xp.where(flat, xp.where(reach >= 0, reach, 0.0) ** 2, hi)
    lo = xp.where(empty | (flat & (reach < 0)), xp.inf, lo)
    return xp.max(lo, axis=-1), xp.min(hi, axis=-1)


def ramp_offsets(q: Affine, delta, accel, level: float = 1.0):
    """The ends' path accelerations' terms in the ramps (`ramp_interval`'s offset): -first_0 u_0 / Delta_0 at the
    start (..., dof), first_k u_N / Delta_{N-1} at nodes N-1, N (..., 2, dof), from accel (..., 2) = (u_0, u_N);
    times `level` (END_LEVEL where the end segments hold (4 u - u_e) / 3: the ramp climbs 4/3 of u - u_e)."""
    xp = xp_of(q.first, accel)
    start = -level * q.first[..., 0, :] * accel[..., 0, None] / delta[0]
    end = level * q.first[..., -2:, :] * accel[..., 1, None, None] / delta[-1]
    return start, end


def step_terms(q: Affine, delta, left: bool, rest=None):
    """A step family's rows Q_b - Q_a on (x_k, x_{k+1}, x_{k+2}), k = 0..N-2: coefficients (..., N-1, 3, dof) and
    offsets (..., N-1, dof). Forward: Q_{k+1}^+ - Q_k^+; left: Q_{k+2}^- - Q_{k+1}^-. `delta`: the steps of u
    (`level_steps`); `rest`: that side's rests (`level_rests`; default q.rest)."""
    xp = xp_of(q.first, q.second)
    rest = q.rest if rest is None else rest
    if left:  # Q_c^- - rest_c = own x_c + prev x_{c-1}, c = 1..N
        own, prev = q.backward(delta)
        coef = xp.stack([-prev[..., :-1, :], prev[..., 1:, :] - own[..., :-1, :], own[..., 1:, :]], axis=-2)
        return coef, rest[..., 2:, :] - rest[..., 1:-1, :]
    own, nxt = q.forward(delta)  # Q_c^+ - rest_c = own x_c + next x_{c+1}
    coef = xp.stack([-own[..., :-2, :], own[..., 1:-1, :] - nxt[..., :-2, :], nxt[..., 1:-1, :]], axis=-2)
    return coef, rest[..., 1:-1, :] - rest[..., :-2, :]


def _limited(lo, hi):
    """The joints limited on some side at some node (and path), as an index array (numpy bounds)."""
    return np.flatnonzero(np.any(np.isfinite(lo) | np.isfinite(hi), axis=tuple(range(np.ndim(lo) - 1))))


def problem(quantities: dict, delta, lower: dict, upper: dict, names, select: bool = True, slope=None,
            ends=None, accel=None, levelled: bool = False) -> Problem:
    """The rows of the families `names` (see `families`) for quantities {"path": Affine, "torque": Affine, ...}
    and bounds {kind: (..., N+1, dof)} (per node, broadcastable), in one unit of time throughout. `slope`
    (optional, (..., 1 or N+1, dof)): the torque limit's speed slope k, which adds +-k |q'| sqrt(x) to the upper
    and lower torque rows (tau + k |qd| <= upper, tau - k |qd| >= lower), as `Second.root` with the torque's own.

    select=True (numpy bounds) keeps only the joints limited somewhere (the others would be rows with infinite
    bounds); select=False keeps every joint (for traced bounds, whose finiteness is not known). `ends` (..., 2),
    optional: the fixed x_0, x_N of moving ends (`Problem.ends`), from which the ramps run (see `ramp_interval`);
    `accel` (..., 2), optional (with `ends`): the ends' path accelerations u_0, u_N (`Problem.accel`), the ramps'
    E (default 0: the path's acceleration at constant speed). `levelled` (third-order limits with
    jerk_sides="both"): the rows of the end segments bound the level (4 u - u_e) / 3 that the time law holds
    there (END_LEVEL), not u."""
    path = quantities["path"]
    steps = level_steps(delta, levelled)
    xp = xp_of(path.first, path.second)
    cap = xp.full(path.first.shape[:-1], xp.inf)
    floor = None
    second, third = [], []
    for name in names:
        kind, which, form = FAMILIES[name]
        q = quantities[which]
        shape = q.first.shape
        # which joints are limited, from the bounds as given: a family without limits costs no broadcasts
        full = np.shape(lower[kind])[-1:] == shape[-1:] == np.shape(upper[kind])[-1:]
        jj = (_limited(lower[kind], upper[kind]) if full else None) if select else np.arange(shape[-1])
        if jj is not None and not len(jj):
            continue
        lo, hi = (xp.broadcast_to(b[kind], shape) for b in (lower, upper))
        jj = _limited(lo, hi) if jj is None else jj
        if not len(jj):
            continue
        plus, minus = level_rests(q, accel, levelled)
        pick = (lambda v: v) if len(jj) == shape[-1] else (lambda v: v[..., jj])
        if form == "speed":
            cap = xp.minimum(cap, power_cap(pick(q.first), pick(lo), pick(hi), 0.5))
        elif form == "square":  # first x within the squared bounds
            cap = xp.minimum(cap, power_cap(pick(q.first), pick(lo) * xp.abs(pick(lo)), pick(hi) ** 2, 1.0))
        elif form == "ramps":
            start, end = (pick(v) for v in ramp_terms(q, delta, steps))
            lo, hi = pick(lo), pick(hi)
            node = np.arange(shape[-2])  # x_1 and x_{N-1} (one node when N = 2)
            if ends is None:
                first = power_cap(start, lo[..., 0, :], hi[..., 0, :], 1.5)
                last = xp.minimum(power_cap(end[..., 0, :], lo[..., -2, :], hi[..., -2, :], 1.5),
                                  power_cap(end[..., 1, :], lo[..., -1, :], hi[..., -1, :], 1.5))
            else:
                offs = ((None,) * 3 if accel is None else
                        (lambda o: (o[0], o[1][..., 0, :], o[1][..., 1, :]))(
                            [pick(v) for v in ramp_offsets(q, delta, accel, END_LEVEL if levelled else 1.0)]))
                (f_lo, first), *tail = (ramp_interval(c, lo[..., k, :], hi[..., k, :], ends[..., e], o)
                                        for (c, k, e), o in zip(((start, 0, 0), (end[..., 0, :], -2, 1),
                                                                 (end[..., 1, :], -1, 1)), offs))
                l_lo, last = xp.maximum(tail[0][0], tail[1][0]), xp.minimum(tail[0][1], tail[1][1])
                floor = xp.zeros(shape[:-1]) if floor is None else floor
                floor = xp.maximum(floor, xp.where(node == 1, f_lo[..., None], 0.0))
                floor = xp.maximum(floor, xp.where(node == shape[-2] - 2, l_lo[..., None], 0.0))
            cap = xp.minimum(cap, xp.where(node == 1, first[..., None], xp.inf))
            cap = xp.minimum(cap, xp.where(node == shape[-2] - 2, last[..., None], xp.inf))
        elif form in ("node", "node_left"):
            root = None
            k = None if slope is None or kind != "torque" else slope
            if q.root is not None or k is not None:  # (upper, lower) coefficients of sqrt(x_k) at node k
                r = xp.zeros_like(q.first) if q.root is None else q.root
                spread = 0.0 if k is None else k * xp.abs(path.first)  # k |q'| sqrt(x) = k |qd|
                root = (r + spread, r - spread)
            if form == "node":
                own, nxt = q.forward(steps)
                second.append(Second(pick(own), pick(nxt), pick(lo - plus), pick(hi - plus), jj, name,
                                     None if root is None else tuple(pick(v) for v in root)))
                continue
            # Q_k^- - rest_k = own_k x_k + prev_k x_{k-1} as segment k-1's row, k < N (its root term on x_k: at=1)
            own, prev = q.backward(steps)  # (Q_N^- is the node row N's Q_N^+: its row N-1 has no bounds; row N empty)
            none = xp.zeros_like(own[..., :1, :])
            pad = lambda v, fill: xp.concatenate([v[..., 1:-1, :], none + fill, none + fill], axis=-2)
            later = lambda v: pick(xp.concatenate([xp.broadcast_to(v, shape)[..., 1:, :], none], axis=-2))
            second.append(Second(pick(xp.concatenate([prev, none], axis=-2)), pick(xp.concatenate([own, none], axis=-2)),
                                 pick(pad(lo - minus, -xp.inf)), pick(pad(hi - minus, xp.inf)), jj, name,
                                 None if root is None else tuple(later(v) for v in root), at=1))
        else:  # bounds of the node where the step is centred (k + 1)
            left = form == "step_left"
            coef, offset = step_terms(q, steps, left, minus if left else plus)
            third.append(Third(pick(coef), pick(offset), pick(lo[..., 1:-1, :]), pick(hi[..., 1:-1, :]), jj, name))
    second = [f if f.root is None else dataclasses.replace(f, cap=cap) for f in second]  # the chords' caps
    if ends is not None:  # an end state at its cap to rounding (a join at a velocity-limited node) is at the cap
        at = cap[..., np.array([0, -1])]
        ends = xp.where((ends > at) & (ends <= at * (1 + END_RTOL)), at, ends)
    return Problem(delta=delta, x_cap=cap, second=tuple(second), third=tuple(third), ends=ends, x_floor=floor,
                   accel=accel)


def values(quantities: dict, delta, x, names, accel=None, levelled: bool = False) -> dict:
    """The families' values at profiles x (..., N+1) as the physical quantities they bound (not the rows' forms):
    {"velocity": q' sdot (..., N+1, dof), "tool_speed": |v| sdot (..., N+1, 1), "acceleration"/"torque"/
    "tool_acceleration": Q^+ (..., N+1, dof or 13), "jerk"/"torque_rate" and
    "_left" step families: the step divided by h (..., N-1, dof), "_ramps": (start (..., dof), end (..., 2,
    dof))}; not the "_left" node families (no result reports them). Where dt is
    undefined (a path at rest) the steps and ramps are 0. `levelled`: as `problem`'s (the end segments' level)."""
    xp = xp_of(x)
    steps = level_steps(delta, levelled)
    dt = timing.segment_times(x, delta)
    dt = xp.where(xp.isfinite(dt), dt, 0.0)
    h = timing.mean_steps(dt)[..., None]
    out = {}
    for name in names:
        _, which, form = FAMILIES[name]
        q = quantities[which]
        plus, minus = level_rests(q, accel, levelled)
        if form == "speed":
            out[name] = q.first * xp.sqrt(x)[..., None]
        elif form == "square":
            out[name] = xp.sqrt(q.first * x[..., None])
        elif form == "ramps":  # from and to the ends' states (x_e, u_e) (default u_e = 0; at rest: the rest values)
            level = forward_values(q, x, steps, plus)  # Q^+ (with `levelled`, the end segments' at their level)
            u_end = lambda e: xp.zeros_like(x[..., e]) if accel is None else accel[..., e]
            held = lambda k, e: Affine(*(None if v is None else v[..., k, :] for v in
                                         (q.first, q.second, q.rest, q.root))).at(x[..., e], u_end(e))
            over = lambda v, d: xp.where(d > 0, v / safe(xp, d / 2), 0.0)
            first, last = dt[..., :1], dt[..., -1:]
            out[name] = (over(level[..., 0, :] - held(0, 0), first),
                         xp.stack([over(held(-2, -1) - level[..., -2, :], last),
                                   over(held(-1, -1) - level[..., -1, :], last)], axis=-2))
        elif form == "node":
            out[name] = forward_values(q, x, steps, plus)
        else:
            left = form == "step_left"
            coef, offset = step_terms(q, steps, left, minus if left else plus)
            step = Third(coef, offset, None, None).values(x)
            out[name] = xp.where(h > 0, step / safe(xp, h), 0.0)
    return out


def forward_values(q: Affine, x, delta, rest=None):
    """Q^+ at profiles x (..., N+1): (..., N+1, dof); `delta` the steps of u and `rest` the forward side's rests
    (`level_steps`, `level_rests`; default delta and q.rest)."""
    own, nxt = q.forward(delta)
    value = Second(own, nxt, None, None).values(x) + (q.rest if rest is None else rest)
    return value if q.root is None else value + q.root * xp_of(x).sqrt(x)[..., None]


def lagrangian(p: Problem, x, mu: dict):
    """sum_i mu_i G_i(x) over the rows of p written G <= 0: caps x - cap (and floors floor - x); node rows value -
    upper and lower - value; step rows value - upper h and lower h - value. mu: {"cap": (N+1,), ["floor": (N+1,),]
    name: (2, rows, J)} (upper side first). An infinite bound (with its zero multiplier) contributes nothing."""
    xp = xp_of(x, p.x_cap)
    finite = lambda v: xp.where(xp.isfinite(v), v, 0.0)
    pair = lambda m, value, lo, hi: xp.sum(m[0] * (value[0] - finite(hi))) + xp.sum(m[1] * (finite(lo) - value[1]))
    total = xp.sum(mu["cap"] * (x - finite(p.x_cap)))
    if p.x_floor is not None and "floor" in mu:
        total = total + xp.sum(mu["floor"] * (p.x_floor - x))
    for f in p.second:
        total = total + pair(mu[f.name], f.sides(x), f.lower, f.upper)
    if p.third:
        h = timing.mean_steps(timing.segment_times(x, p.delta))[..., None]
        for f in p.third:
            value = f.values(x)
            total = total + pair(mu[f.name], (value, value), f.lower * h, f.upper * h)
    return total


def active(p: Problem, x, rtol: float = 1e-4):
    """Which sides of p's rows are active at x (within rtol of the bound, relative to it): cap (..., N+1) and,
    per family of p.second and p.third, an (upper, lower) pair shaped like its rows. A multiplier of an inactive
    side is zero at a KKT point (complementary slackness); the solvers' duals there are noise (an interior
    point's are never exactly zero), which this removes. rtol is loose because x is the SLP's iterate, within
    about sqrt(tol) of the vertex where the dual LP's multipliers live (1e-7 dropped real multipliers: a gradient
    0.24% off on a test path; 1e-4 agrees with keeping every multiplier to 2e-8)."""
    xp = xp_of(x, p.x_cap)
    near = lambda slack, bound: slack <= rtol * xp.abs(bound)
    cap = xp.isfinite(p.x_cap) & near(p.x_cap - x, p.x_cap)
    sides = lambda value, lo, hi: (xp.isfinite(hi) & near(hi - value[0], hi), xp.isfinite(lo) & near(value[1] - lo, lo))
    second = tuple(sides(f.sides(x), f.lower, f.upper) for f in p.second)
    third = ()
    if p.third:
        h = timing.mean_steps(timing.segment_times(x, p.delta))[..., None]
        third = tuple(sides((f.values(x),) * 2, f.lower * h, f.upper * h) for f in p.third)
    return cap, second, third


def time_unit(b: Samples, bounds) -> np.ndarray:
    """Per-path time unit tau (B,): 1 / sqrt of the median over nodes of the tightest single-node estimate of x."""
    mag = lambda kind: np.minimum(-bounds.lower[kind], bounds.upper[kind])[..., None, :]  # (B or 1, 1, dof)
    v, a, j = mag("velocity"), mag("acceleration"), mag("jerk")
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        adq, addq = np.abs(b.dq), np.abs(b.ddq)
        caps = [(v / adq) ** 2, a / (adq + addq), (j / (adq + addq)) ** (2 / 3)]
        if b.dyn is not None:
            m, c, g = b.dyn
            caps.append(np.maximum(mag("torque") - np.abs(g), 0.0) / (np.abs(m) + np.abs(c)))
        caps = np.stack(caps, axis=-1)
        caps = np.where(np.isnan(caps), np.inf, caps).min(axis=(-1, -2))  # (B, N+1)
    caps = np.where(np.isfinite(caps) & (caps > 0), caps, np.nan)
    caps = np.sort(np.where(np.all(np.isnan(caps), axis=1, keepdims=True), 1.0, caps), axis=1)  # NaN last
    n = np.sum(~np.isnan(caps), axis=1, keepdims=True)  # the median of the finite ones (nanmedian, 20x faster)
    scale = 0.5 * (np.take_along_axis(caps, (n - 1) // 2, 1) + np.take_along_axis(caps, n // 2, 1))[:, 0]
    return 1.0 / np.sqrt(scale)


def batch_problems(b: Samples, idx, bounds, tau, boundary_jerk: bool, derate=None,
              jerk_sides: str = "forward", ends=None, accel=None, levelled: bool = False) -> Problem:
    """The rows of paths idx (n,), each in its own time unit tau[idx], built for all of them at once: one
    Problem whose arrays lead with the path axis (delta, the grid's, is shared); `.take(k)` is path idx[k]'s.
    A joint limited in some of the paths only has infinite bounds in the others. `derate` (optional, one per
    path) maps a limit kind to per-node factors (N+1, dof) in (0, 1] on its bounds (the dense-check repair).
    `ends` (B, 2), optional: every path's fixed x_0, x_N in seconds (sdot^2 of its start and end states);
    `accel` (B, 2), optional (with `ends`): their path accelerations u_0, u_N (sddot) in 1/s^2. `levelled`: the
    end segments' level (`problem`; `levelled`)."""
    idx = np.asarray(idx)
    sb = bounds.take(idx).scaled(tau[idx][:, None])  # (n, dof) bounds
    n1, dof = len(b.s), b.dq.shape[-1]
    shrunk = {kind for d in (derate or ()) for kind in d}
    factor = {kind: np.stack([d.get(kind, np.ones((n1, width(kind, dof)))) for d in derate]) for kind in shrunk}
    lower = {kind: v[:, None] * factor.get(kind, 1.0) for kind, v in sb.lower.items()}  # (n, 1 or N+1, dof)
    upper = {kind: v[:, None] * factor.get(kind, 1.0) for kind, v in sb.upper.items()}
    dq = b.dq[idx]
    quantities = {"path": Affine(dq, b.ddq[idx], np.zeros_like(dq))}
    kinds = KINDS
    if b.dyn is not None:  # tau - g = (c x + m u) / tau^2 in seconds: g is scaled by tau^2 with the rest
        unit = tau[idx][:, None, None]
        quantities.update({k: q.scaled(unit) for k, q in
                           dynamic_quantities(*(d[idx] for d in b.dyn), dq, b.friction).items()})
    else:
        kinds = tuple(k for k in KINDS if k not in ("torque", "torque_rate"))
    if b.tool is not None:
        quantities.update(tool_quantities(*(t[idx] for t in b.tool)))
    else:
        kinds = tuple(k for k in kinds if k not in TOOL_KINDS)
    names = families(kinds, jerk_sides, boundary_jerk)
    slope = None if sb.slope is None else sb.slope[:, None]
    return problem(quantities, np.diff(b.s), lower, upper, names, slope=slope,
                   ends=None if ends is None else np.asarray(ends)[idx] * (tau[idx] ** 2)[:, None],
                   accel=None if accel is None else np.asarray(accel)[idx] * (tau[idx] ** 2)[:, None],
                   levelled=levelled)


def third_order(limits, robot: bool) -> bool:
    """Whether `limits` give a third-order family (`family_names`: jerk, or with a robot torque rate): then the
    time law ramps the acceleration from and to the ends' (`trajectory.py`)."""
    return limits is not None and third_order_names(family_names(limits, robot, "forward", True))


def levelled(limits, jerk_sides: str, robot: bool) -> bool:
    """Whether the rows of the end segments bound the time law's level there (`problem`'s `levelled`): under
    third-order limits with jerk_sides="both", the rows that describe the sampled trajectory."""
    return jerk_sides == "both" and third_order(limits, robot)


def third_order_names(names) -> bool:
    """`third_order` from family names (`family_names`)."""
    return any(FAMILIES[name][0] in ("jerk", "torque_rate") for name in names)


def levelled_names(names) -> bool:
    """`levelled` from the family names of the given limits (`family_names`: "_left" families with "both")."""
    return third_order_names(names) and any(name.endswith("_left") for name in names)


def family_names(limits: Limits, robot: bool, jerk_sides: str, boundary_jerk: bool) -> tuple:
    """The constraint families (`families`) of the limits that are given (not None); the torque and tool
    terms only with a robot. They name the multipliers that the sensitivity receives."""
    dynamic = ("torque", "torque_rate") + TOOL_KINDS
    kinds = [k for k in KINDS if getattr(limits, k) is not None and (robot or k not in dynamic)]
    return families(kinds, jerk_sides, boundary_jerk)
