"""`retime`: the public entry point, which runs the stages in order: the paths sampled on the grid with their
dynamics (`samples`), the rows of every constraint family (`constraints`), the backend (HiGHS per path through the
SLP loop of `slp`, or the batched `ipm`), the results (`result`), the dense-check repair (`dense`) and the robot's
joint ranges (`trajectory`); it validates the inputs first, screens paths that cannot move, and picks the backend.

Internally every path is solved in its own time unit (nondimensionalised): limits (v, a, j) in a unit of tau
seconds become (v tau, a tau^2, j tau^3) (torque terms likewise, see `Bounds.scaled`), with tau chosen so that x
is of order one. The problem is invariant under this scaling, so very short paths and very loose or tight limits
stay well conditioned.
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import inspect
import time

import jax
import numpy as np

from . import path as path_mod
from . import _cache, constraints, dense, result, samples, slp, trajectory
from . import ends as ends_mod
from .backend import HighsBackend
from .ipm import NO_START, NOT_STARTED, IpmBackend
from .limits import TOOL_KINDS, Limits, normalise
from .result import RetimeResult, Status


JERK_SIDES = constraints.JERK_SIDES
IPM_MIN_BATCH = 256  # on a CPU, backend=None takes the IPM's plain program from this many paths on (see the README)


@dataclasses.dataclass(frozen=True)
class Duals:
    """What `solve_batch(..., duals=True)` gives the sensitivity: the multipliers {family: (B, ...)} in seconds
    (`result.multipliers`), and the samples that the rows were built from (the gradient's Lagrangian reuses
    their states and robot terms)."""

    multipliers: dict
    samples: samples.Samples


@dataclasses.dataclass(frozen=True)
class _WhenCompiled:
    """`backend=None` on a CPU: the IPM where its program for the batch's rows is ready, else HiGHS, while a
    detached low-priority process compiles the IPM's tuned program into the disk cache for the next call. Ready
    means compiled (in this process or on disk) for IPM_MIN_BATCH paths or more, and the tuned form on disk for
    fewer, where the plain form's gain over HiGHS is smaller. A first call is never slower than HiGHS; each call
    uses one solver for all its paths."""

    small: bool = False
    ipm: IpmBackend = IpmBackend()

    def choose(self, problems: constraints.Problem, deferred: list | None = None):
        """The IPM where ready, else HiGHS; then the tuned form's background compilation is appended to
        `deferred` (started at once without it), for the caller to start once its own solve is done: on two
        cores it slowed a first call by 1.3x while HiGHS solved. A program once ready stays so (`_READY`); for
        a small batch, while a compilation that this process started runs, nothing new is to be found on disk:
        both checks (about 3 ms, a path's packing and the cache's key) are skipped."""
        key = (self.small, _signature(problems))
        if key in _READY:
            return self.ipm
        if self.small and _cache.compiling():
            return HighsBackend()
        if self.ipm.ready(problems, tuned=self.small):
            _READY.add(key)
            return self.ipm
        start = lambda: self.ipm.compile_in_background(problems)
        deferred.append(start) if deferred is not None else start()
        return HighsBackend()


_READY: set = set()  # (small, `_signature`) whose IPM program `_WhenCompiled` found ready


def _signature(p: constraints.Problem) -> tuple:
    """What the IPM's compiled program for a batch's rows depends on on a CPU (`IpmBackend._first_call` pads
    every batch to one group): the grid's size and each family's name, columns and form."""
    second = tuple((f.name, np.shape(f.self_)[-1], f.root is None, f.at) for f in p.second)
    return (np.shape(p.x_cap)[-1], second, tuple((f.name, np.shape(f.coef)[-1]) for f in p.third),
            p.ends is not None, p.accel is not None)  # moving ends: the packed arrays hold the ends and
    # floors, given accelerations also the ends' u (`ipm._with_ends`)


def _backend(backend, n_paths: int, third_order: str = "slp"):
    """A backend strategy object from None / "highs" / "ipm" / an instance. None: the IPM on an accelerator; on a
    CPU the IPM once it is compiled (`_WhenCompiled`), else HiGHS; HiGHS for the one-shot baselines, which need
    it."""
    if backend is None:
        if jax.config.jax_disable_jit:  # the user's jax.disable_jit(): the IPM's loops would run op by op
            return HighsBackend()
        if jax.default_backend() != "cpu":
            return HighsBackend() if third_order != "slp" else IpmBackend()
        small = n_paths < IPM_MIN_BATCH
        if third_order != "slp" or (small and _cache.directory() is None):  # a small batch needs the disk's form
            return HighsBackend()
        return _WhenCompiled(small=small)
    if backend == "highs":
        return HighsBackend()
    if backend == "ipm":
        return IpmBackend()
    if isinstance(backend, str):
        raise ValueError(f"backend: expected 'highs', 'ipm' or a backend object, got {backend!r}")
    return backend


class _Quiet:
    """The progress bar that shows nothing: tqdm's disabled one took 0.15 ms of a one-path call to make."""

    def set_description(self, *args, **kwargs):
        pass

    reset = update = close = set_description


def _progress(show: bool, total: int):
    """A progress bar (tqdm, on stderr when it is a terminal) from the call's start, or one that shows nothing."""
    if not show:
        return _Quiet()
    import tqdm

    return tqdm.tqdm(total=total, unit="path", leave=False, disable=None)


def _held_torque(b: samples.Samples) -> np.ndarray:
    """The torque at the slowest motion (B, N+1, dof), as the torque rows have it at x -> 0: gravity plus the
    joints' Coulomb friction f_c sign(q') (`constraints.torque_quantity`'s rest value)."""
    g = b.dyn[2]
    return g if b.friction is None or not np.any(b.friction[1]) else g + b.friction[1] * np.sign(b.dq)


def _gravity_excess(b: samples.Samples, bounds, nodes=None) -> list:
    """Per path (B,): (node, joint, limit) of the first node (of `nodes`, default all; in node-then-joint order)
    where the torque at the slowest motion (gravity, with the joints' Coulomb friction: `_held_torque`) exceeds
    the path's torque limit, or None; computed for the whole batch at once."""
    n = len(b.valid)
    if b.dyn is None:
        return [None] * n
    lo, hi = (np.broadcast_to(v["torque"], (n, b.dq.shape[-1]))[:, None] for v in (bounds.lower, bounds.upper))
    g = _held_torque(b) if nodes is None else _held_torque(b)[:, nodes]
    over = ((g > hi) | (g < lo)).reshape(n, -1)
    first = np.argmax(over, axis=1)
    out = [None] * n
    for i in np.flatnonzero(over.any(axis=1)):
        k, j = divmod(int(first[i]), g.shape[-1])
        out[i] = (k if nodes is None else nodes[k]), j, (hi if g[i, k, j] > 0 else lo)[i, 0, j]
    return out


def _gravity_words(b: samples.Samples, i: int, k: int, j: int) -> str:
    """'gravity torque G' at path i's node k, joint j, and the Coulomb friction that the rows add there."""
    g = b.dyn[2][i][k, j]
    friction = _held_torque(b)[i][k, j] - g
    return f"gravity torque {g:.4g}" + (f" with Coulomb friction {friction:+.4g}" if friction else "")


def retime(waypoints, limits: Limits, knots=None, n_grid: int = 100, grid=None, boundary_jerk: bool = True,
           bc_type: str = "not-a-knot", *, robot=None, tol: float = 1e-9, max_iter: int = 100, backend=None,
           workers: int | None = None, dense_check: float | None = None, dense_tol: float = 1e-3,
           dense_rounds: int = 50, progress: bool = False, third_order: str = "slp",
           jerk_sides: str | None = None, time_limit: float | None = None, start_velocity=None,
           end_velocity=None, start_speed=None, end_speed=None, start_acceleration=None,
           end_acceleration=None) -> RetimeResult:
    res = solve_batch(waypoints, limits, knots, n_grid, grid, boundary_jerk, bc_type, robot=robot, tol=tol,
                      max_iter=max_iter, backend=backend, workers=workers, merge_repeated=True,
                      dense_check=dense_check, dense_tol=dense_tol, dense_rounds=dense_rounds,
                      progress=progress, third_order=third_order, jerk_sides=jerk_sides,
                      time_limit=time_limit, start_velocity=start_velocity, end_velocity=end_velocity,
                      start_speed=start_speed, end_speed=end_speed, start_acceleration=start_acceleration,
                      end_acceleration=end_acceleration)[0]
    return dataclasses.replace(res, **trajectory.position_fields(res))  # the robot's joint ranges (trajectory.py)


def solve_batch(waypoints, limits: Limits, knots=None, n_grid: int = 100, grid=None, boundary_jerk: bool = True,
                bc_type: str = "not-a-knot", *, robot=None, tol: float = 1e-9, max_iter: int = 100, backend=None,
                workers: int | None = None, duals: bool = False, merge_repeated: bool = False,
                dense_check: float | None = None, dense_tol: float = 1e-3, dense_rounds: int = 50,
                progress: bool = False, third_order: str = "slp", jerk_sides: str | None = None,
                time_limit: float | None = None, start_velocity=None, end_velocity=None, start_speed=None,
                end_speed=None, start_acceleration=None, end_acceleration=None):
    """Time-optimal retiming of one path (W, dof) or a batch (B, W, dof) of paths, from rest to rest unless
    `start_velocity` / `end_velocity` (or `start_speed` / `end_speed`) say otherwise.

    `waypoints` may also be a `SampledPath` (then `knots`, `n_grid`, `grid` and `bc_type` are not used).
    Limits: see `Limits`; with a `robot` (`jtotp.Robot`), torque and torque-rate limits apply too, and
    `limits.torque=None` takes the model's own torque limits (`robot.torque_source` says from where).
    The path is `scipy.interpolate.CubicSpline(knots, waypoints, bc_type, axis=0)` with chord-length knots by
    default (consecutive repeated waypoints are merged first); the grid is `n_grid` equal steps in s, or `grid`;
    with `dense_check` under jerk or torque-rate limits and both ends at rest, `n_grid` steps graded at the ends
    (`path.graded_grid`: the first and last three grow as k^3, from 1/27 of the middle's).
    With `boundary_jerk` the acceleration ramps from and to zero at the ends within the jerk limit.
    A node's acceleration (and torque) is two-valued: qdd_k^+ with the next segment's sddot u_k, qdd_k^- with
    u_{k-1}. `jerk_sides="forward"` limits the paper's discrete jerk, the change of qdd^+ over the mean step;
    "both" limits that of qdd^- too. The sampled trajectory's jerk mixes a node's jump with the next segment's
    change of acceleration, which "forward" leaves free: on COPP's protocol paths at 1000 intervals the samples'
    jerk reaches 2.95x the limit ("both": 1.55x, at +0.06% motion time; see the README). Under jerk or
    torque-rate limits "both" also bounds the end segments' accelerations (and torques) at the level
    (4 u - u_e) / 3 that the sampled trajectory holds there (`constraints.END_LEVEL`; "forward" bounds u, which
    leaves those samples up to 4/3 over). Default (None): "both" with `dense_check`, else "forward". `tol` is the relative model gap at which the SLP stops;
    `max_iter` caps the LPs per path; `workers` threads solve the paths' LPs in parallel (default: all cores).
    `backend`: "highs", "ipm", a backend object, or None: the IPM on an accelerator; on a CPU the IPM where its
    program is ready (compiled, for `IPM_MIN_BATCH` paths or more; its tuned form in the disk cache, for fewer),
    else HiGHS while the IPM compiles in the background (`tol` and `max_iter` are HiGHS's; the IPM has its own).

    `dense_check=rate_hz` makes the sampled trajectories (`res[i].sample(rate_hz)`) respect every limit to
    `dense_tol`: a path whose dense samples exceed a limit by more is re-solved with that limit's bounds shrunk
    at the nodes next to the excess, by the measured ratio, up to `dense_rounds` times (then MAX_ITER).
    `res.grid_duration` is the motion time before the repair (with the same `jerk_sides`), `res.dense_ratio` the
    final worst ratio.
    `progress` shows a progress bar (tqdm, on stderr when it is a terminal) from the call's start, which names
    the stage (sampling and dynamics, then the solver; each compiled once per machine). `third_order` = "tangent" or
    "pseudo" replaces the method by a one-shot baseline of the paper's evaluation (see `slp.solve`).
    `time_limit` (seconds of wall time, counted from the call's start: sampling and any compilation included):
    every SLP iterate is feasible, so a path still iterating when it runs out keeps its best feasible profile,
    with `Status.TIME_LIMIT`; a path not started by then gets its first feasible iterate (one LP, and with
    third-order limits a profile scaled down into them). backend None picks HiGHS, whose every LP iterate is
    feasible. With the IPM, whose iterates inside a call are not kept, the deadline is checked between its calls
    (on a CPU of at most `ipm.DEADLINE_TASK` paths each; a call started before it runs to its end, so the call can
    end after it by about one call's time, a few milliseconds per path): the paths solved are OK, and those of
    the calls not started get HiGHS's first feasible iterate, with Status.TIME_LIMIT; where the IPM's program for
    the batch is not compiled yet (in memory or on disk), HiGHS solves the call instead, since a compilation
    would run past any budget. The dense check then repairs only the paths that converged.
    `start_velocity`, `end_velocity`: joint velocities (dof,) or (B, dof) at s = 0 and s = 1 (default: rest),
    each parallel to the path's tangent q' there and pointing forward (a ValueError names the angle otherwise);
    a moving end is x_0 (x_N) = |v|^2 / |q'|^2, held fixed. Its acceleration is the path's at that constant speed
    (sddot = 0: q'' sdot^2, zero on a straight line): with jerk or torque-rate limits the acceleration ramps from
    and to it within them, as at rest (the ramp rows bound x_1 and x_{N-1} from both sides); without them the
    first and last segments' acceleration starts at once. Both backends, per path of a batch (at rest and moving
    paths in one call); backend None chooses as for paths at rest. A path whose moving end the IPM's interior
    starts cannot leave within the rows (`ipm.NO_START`, not proven infeasible) is solved by HiGHS instead.
    `start_speed`, `end_speed` instead: joint speeds |qd| [rad/s] (a number, or (B,)) along the tangent there.
    `start_acceleration`, `end_acceleration`: joint accelerations (dof,) or (B, dof) at s = 0 and s = 1 (default:
    the path's at constant speed as above; at rest zero), for replanning from an accelerating robot and for
    joining segments where they accelerate. A joint acceleration along the path is q'' sdot^2 + q' sddot: the
    given one's component off q' must equal q'' sdot^2's (within 1e-6 of its size), else a ValueError names
    the end, the path, the mismatch and what it must be; the end's path acceleration sddot_e is its component
    along q' (`res.end_sddot`). From rest one is taken too (a start at sdot = 0 with sddot_e > 0, an end with
    sddot_e < 0; the other sign, which would run the path backwards, is a ValueError). With jerk or torque-rate
    limits the ramps run from and to that state (the joint acceleration, and the torque tau(sdot_e^2,
    sddot_e)), and the sampled trajectory starts (ends) with it; without them the first (last) segment's
    acceleration starts at once, a step from the given one, as at every node. Either way the given state
    itself must lie within the acceleration and torque limits, and with a jerk limit a start that decelerates
    (an end that accelerates) must be turnable before its speed reaches zero (sdot_e >= sddot_e^2 / (2 j), j
    the path's jerk bound min_j J_j / |q'_j|, to first order in the path's curvature); else the path is
    INFEASIBLE with a message naming the limit. Both backends, per path of a batch (paths at rest, moving and
    accelerating in one call; backend None chooses as for moving ends); the IPM may find no start next to an
    accelerating end where HiGHS needs none (then that path is INFEASIBLE where TOPP-RA's backward pass proves
    it, else solved by HiGHS, its message saying so). `motion_time` does not take them.
    """
    deadline = None
    if time_limit is not None:
        if isinstance(time_limit, bool) or not (np.isfinite(time_limit) and time_limit >= 0):
            raise ValueError(f"time_limit: expected a finite number of seconds >= 0, got {time_limit!r}")
        solve = getattr(backend, "solve_batch", None)
        if solve is not None and "deadline" not in inspect.signature(solve).parameters:
            raise ValueError(f"time_limit: the batched backend {type(backend).__name__} takes no deadline (its "
                             "solve_batch has no `deadline` argument); use backend='highs', 'ipm' or None")
        deadline = time.monotonic() + float(time_limit)
        backend = HighsBackend() if backend is None else backend
    if third_order not in slp.THIRD_ORDER:
        raise ValueError(f"third_order: expected one of {slp.THIRD_ORDER}, got {third_order!r}")
    if jerk_sides is None:
        jerk_sides = "forward" if dense_check is None else "both"
    if jerk_sides not in JERK_SIDES:
        raise ValueError(f"jerk_sides: expected one of {JERK_SIDES}, got {jerk_sides!r}")
    if dense_check is not None:
        if isinstance(waypoints, path_mod.SampledPath):
            raise ValueError("dense_check needs the spline: pass waypoints, not a SampledPath")
        if not dense_check > 0 or not dense_tol > 0 or int(dense_rounds) != dense_rounds or dense_rounds < 0:
            raise ValueError(f"dense_check (rate in Hz) and dense_tol must be positive and dense_rounds a "
                             f"non-negative integer, got {dense_check!r}, {dense_tol!r}, {dense_rounds!r}")
    if bc_type not in path_mod.BC_TYPES:
        raise ValueError(f"bc_type: expected one of {path_mod.BC_TYPES}, got {bc_type!r}")
    if robot is not None and limits is not None and isinstance(limits, Limits) and limits.torque is None:
        limits = limits.replace(torque=robot.limits.torque)
    # the limits are checked against the waypoints' shape before anything is sampled or compiled
    shape = np.shape(waypoints.dq if isinstance(waypoints, path_mod.SampledPath) else waypoints)
    tool = False
    given = ends_mod.check(shape, start_velocity, end_velocity, start_speed, end_speed, start_acceleration,
                           end_acceleration)
    moving_ends = given.moving
    if len(shape) == 3 and shape[0] == 0:
        raise ValueError(f"waypoints: the batch is empty (shape {shape}); pass at least one path")
    if len(shape) in (2, 3):
        if robot is not None and shape[-1] != robot.dof:
            raise ValueError(f"waypoints have {shape[-1]} columns but the robot retimes {robot.dof} joints "
                             f"{list(robot.joint_names)}; pass one column per retimed joint")
        bounds = normalise(limits, shape[-1], n_paths=shape[0] if len(shape) == 3 else 1)
        if not any(bounds.has(kind) for kind in ("velocity", "acceleration", "jerk")):
            raise ValueError("limits: at least one of velocity, acceleration or jerk must be given, "
                             "else the motion time is zero (the problem is unbounded)")
        if robot is None and (bounds.has("torque") or bounds.has("torque_rate")):
            raise ValueError("limits: torque and torque_rate limits need a robot (pass robot=jtotp.Robot...)")
        tool = any(bounds.has(kind) for kind in TOOL_KINDS)
        if tool and (robot is None or robot.tool_site is None):
            raise ValueError("limits: tool_speed and tool_acceleration need a robot with a tool site "
                             "(Robot.default(), or Robot.from_file(..., tool_site=name))")
    # the dense check's grid is graded at ends that ramp from and to rest (`path.graded_grid`)
    graded = dense_check is not None and not moving_ends and constraints.third_order(limits, robot is not None)
    bar = _progress(progress, shape[0] if len(shape) == 3 else 1)
    bar.set_description("sampling the paths" + (" and the robot's dynamics" if robot is not None else "") +
                        " (compiled once per machine)")
    try:
        with jax.enable_x64(True):
            batch, single = samples.sample(waypoints, knots, n_grid, grid, bc_type, robot, merge_repeated, tool,
                                           graded)
    except BaseException:
        bar.close()
        raise
    backend = _backend(backend, len(batch.valid), third_order)
    if getattr(backend, "batched", False) and third_order != "slp":
        raise ValueError(f"third_order={third_order!r} (a baseline) needs backend='highs'")
    dof = batch.dq.shape[-1]
    invalid_message = ("waypoints contain NaN or inf" if merge_repeated or knots is not None else
                       "waypoints contain NaN or inf, or repeated consecutive waypoints (merge them)")
    ends = given.x(batch.dq[:, [0, -1]], batch.valid) if moving_ends else None  # x_0, x_N (B, 2) in seconds
    # u_0, u_N (B, 2) in 1/s^2: the given accelerations' sddot (checked along the path); None: 0 at both
    accel = given.u(batch.dq[:, [0, -1]], batch.ddq[:, [0, -1]], ends, batch.valid) if (
        moving_ends and given.accelerating) else None
    tau = constraints.time_unit(batch, bounds)
    levelled = constraints.levelled(limits, jerk_sides, robot is not None)  # as the gradient's rows (`problem`)
    names = robot.joint_names if robot is not None else tuple(f"q{j}" for j in range(dof))
    moving = batch.valid & (np.max(np.abs(batch.dq), axis=(1, 2)) > 0)

    holding = _gravity_excess(batch, bounds, nodes=[0, len(batch.s) - 1])  # at the ends, where the path rests
    excesses = _gravity_excess(batch, bounds)

    def screen(i):
        """Path i's final (None, status, message) when there is nothing to solve, else None."""
        if not batch.valid[i]:
            return None, Status.INVALID_INPUT, invalid_message
        held = holding[i]
        if held and not (ends is not None and ends[i, held[0] and 1] > 0):  # a moving end does not hold still
            node, j, lim = held
            return None, Status.INFEASIBLE, (
                f"the robot cannot hold still at node {node} (s = {batch.s[node]:g}): "
                f"{_gravity_words(batch, i, node, j)} at joint {names[j]!r} exceeds its torque limit {lim:.4g}")
        if not moving[i]:
            return None, Status.OK, "the path has zero length"
        return None

    def build(items):
        """The problems of items (i,) or (i, derate), as one batched Problem."""
        derate = [item[1] if len(item) > 1 else {} for item in items]
        return constraints.batch_problems(batch, [item[0] for item in items], bounds, tau, boundary_jerk, derate,
                                          jerk_sides, ends, accel, levelled)

    def _cap_name(i, k):
        """Which limit caps path i's speed at node k: the joint velocity limit of the joint that binds, or the
        tool-speed limit."""
        # the side that a forward motion meets: the upper limit where q' > 0, the lower one where q' < 0
        dq, per_path = batch.dq[i, k], lambda v: np.broadcast_to(v, batch.dq.shape[::2])[i]
        vel = np.abs(dq) / np.where(dq >= 0, per_path(bounds.upper["velocity"]), -per_path(bounds.lower["velocity"]))
        joint = f"velocity limit of joint {names[int(np.argmax(vel))]!r}"
        if batch.tool is None or not bounds.has("tool_speed"):
            return joint
        tool = np.linalg.norm(batch.tool[0][i, k]) / np.broadcast_to(bounds.upper["tool_speed"], (len(tau), 1))[i, 0]
        return "tool-speed limit" if tool > vel.max() else joint

    def why(i, p, sol):
        """Where and what makes path i infeasible: gravity beyond a torque limit at a pose the path passes
        through, else the row most violated at the slowest motion the solver allows (or, for third-order rows
        that the scaled-down jerk-free optimum cannot meet, at the smallest scale tried: `Solution.culprit`)."""
        if excesses[i] is not None:
            k, j, lim = excesses[i]
            return (f": {_gravity_words(batch, i, k, j)} at joint {names[j]!r} exceeds its torque limit "
                    f"{lim:.4g} at node {k} (s = {batch.s[k]:g}), a pose the path passes through")
        where = sol.culprit if sol.culprit is not None else slp.worst_row(p, slp.slowest(p))
        if where is None:
            return ""
        name, k, j = where
        if name == "cap":
            what = "the velocity caps (joint, tool-speed and boundary-ramp limits)"
        elif name == "floor":
            what = (f"the {'jerk' if bounds.has('jerk') else 'torque-rate'} limit of the ramp from the moving "
                    f"{'start' if k == 1 else 'end'} (the speed cannot leave the {'start' if k == 1 else 'end'}'s "
                    "faster than it allows) against the velocity caps")
        else:
            kind = constraints.FAMILIES[name][0]
            side = "" if name == kind else f" ({name.replace('_', ' ')} rows)"
            what = (f"the {kind.replace('_', ' ')} limit of the tool point{side}" if kind in TOOL_KINDS else
                    f"the {kind.replace('_', ' ')} limit of joint {names[j]!r}{side}")
        return f": {what} at node {k} (s = {batch.s[k]:g}) cannot be met {sol.culprit_where or 'even at the slowest motion'}"

    def finish_one(i, p, sol):
        note = why(i, p, sol) if sol.lp_status == slp.LPStatus.INFEASIBLE else ""
        status, message = result.status_of(sol, note)
        if duals and status == Status.OK and sol.duals is None:  # never a silent zero gradient
            status, message = Status.SOLVER_ERROR, (f"{message}, but the solve for its KKT multipliers failed: no "
                                                    "gradient (the profile and motion time are valid)")
        return (p, sol), status, message

    def guarded(f):
        def run(*args, **kwargs):
            try:
                return f(*args, **kwargs)
            except Exception as e:  # one path's failure must not take the batch down
                return None, Status.SOLVER_ERROR, f"solver failure: {type(e).__name__}: {e}"
        return run

    def end_state(i, p):
        """(None, INFEASIBLE, message) where path i's start or end state is one that no profile leaves or reaches
        (faster than its caps, a given acceleration beyond a limit, or no speed next to it that meets its ramp),
        else None (either backend: such a state is not the solver's to find)."""
        if p.ends is None:
            return None
        if np.any(p.ends > p.x_cap[[0, -1]]):
            k = 0 if p.ends[0] > p.x_cap[0] else len(batch.s) - 1
            return None, Status.INFEASIBLE, (
                f"the {'start' if k == 0 else 'end'} state at node {k} (s = {batch.s[k]:g}) is faster than the "
                f"{_cap_name(i, k)} allows: path speed sdot {np.sqrt(ends[i, k and 1]):.6g}, at most "
                f"{np.sqrt(p.x_cap[k]) / tau[i]:.6g}")
        if accel is not None:
            over = ends_mod.state_excess(batch, i, ends[i], accel[i], bounds,
                                         names, tuple(v is not None for v in given.acceleration))
            if over is not None:  # the given end acceleration (or its torque) is beyond a limit itself
                return None, Status.INFEASIBLE, over
        if accel is not None and p.x_floor is not None and np.any(np.isinf(p.x_floor)):
            # `ramp_interval`'s empty interval: no speed next to the end meets its ramp (a floor above a velocity
            # cap is the SLP's to find and name, as without accelerations)
            k = int(np.argmax(np.isinf(p.x_floor)))
            e = int(k > len(batch.s) // 2)
            end, segment = ("start", "first") if e == 0 else ("end", "last")
            kind = "jerk" if bounds.has("jerk") else "torque-rate"
            return None, Status.INFEASIBLE, (
                f"the {kind} limit of the ramp {'from' if e == 0 else 'to'} the {end}'s given state (sdot "
                f"{np.sqrt(ends[i, e]):.6g}, sddot {accel[i, e]:.6g}) cannot be met at node {k} (s = "
                f"{batch.s[k]:g}) at any speed there: the {segment} segment's acceleration cannot be that far from "
                f"the {end}'s")
        return None

    def solve_one(i, derate=None, using=None):
        done = screen(i)
        if done is not None:
            return done
        p = build([(i, derate or {})]).take(0)
        fast = end_state(i, p)
        if fast is not None:
            return fast
        return finish_one(i, p, slp.solve(p, using or backend, tol=tol, max_iter=max_iter, duals=duals,
                                          third_order=third_order, deadline=deadline))

    def rescued(items, outs):
        """outs, with the paths that the batched backend could not start (`NO_START`: a moving end that its
        interior starts do not leave within the rows, not known to be infeasible) solved again by HiGHS, which
        needs no start, and those it did not start under the deadline (`NOT_STARTED`: past it, or its program for
        the retry with every row not compiled) solved by HiGHS within what is left of it (past it: one LP, the
        first feasible iterate), and without a deadline those it did not converge on within its step budget
        (MAX_ITER); their messages say so."""
        run = guarded(solve_one)
        why = {NO_START: "solved by HiGHS: the interior-point backend found no strictly feasible start next to its "
                         "moving or accelerating start or end",
               NOT_STARTED: "solved by HiGHS within what was left of the time limit (its first feasible iterate "
                            "once it has run out): the interior-point backend did not start this path"}
        capped = "solved by HiGHS: the interior-point backend did not converge within its step budget"
        for k, out in enumerate(outs):
            if out[0] is None:
                continue
            if out[1] == Status.SOLVER_ERROR and out[0][1].message in why:
                again = run(*items[k], using=HighsBackend())
                outs[k] = again[:2] + (f"{again[2]} ({why[out[0][1].message]})",)
            elif out[1] == Status.MAX_ITER and deadline is None:
                again = run(*items[k], using=HighsBackend())
                outs[k] = again[:2] + (f"{again[2]} ({capped}: {out[2]})",)
        return outs

    workers = workers or _cache.cpu_cores()
    pool, deferred = None, []  # deferred: started once the solve is done (`_WhenCompiled.choose`)
    try:
        def solve_all(items, desc="retime"):
            nonlocal backend, pool
            built = None  # the first items' problems, built once for the choice and the batched solve
            if isinstance(backend, _WhenCompiled) or (deadline is not None and isinstance(backend, IpmBackend)):
                todo = [item for item in items if screen(item[0]) is None]
                built = build(todo) if todo else None
                if isinstance(backend, _WhenCompiled):  # chosen once per call, on the first items (all paths)
                    backend = backend.choose(built, deferred) if todo else HighsBackend()
                if deadline is not None and isinstance(backend, IpmBackend) and todo and not backend.ready(built):
                    backend = HighsBackend()  # under a deadline only a compiled program: compiling runs past it
            bar.reset(len(items))
            if getattr(backend, "batched", False):  # every path's problem in one call of the backend
                bar.set_description(f"{desc}: the batched interior-point solver (compiled once per machine)")
                outs = rescued(items, _solve_batched(items, guarded(screen), build, guarded(finish_one), backend,
                                                     duals, guarded(end_state), built, deadline))
                bar.update(len(items))
                return outs
            bar.set_description(f"{desc}: HiGHS")
            if pool is None and workers > 1 and len(items) > 1:
                pool = concurrent.futures.ThreadPoolExecutor(workers)
            run = guarded(solve_one)
            outs = []
            for out in (pool.map(lambda a: run(*a), items) if pool else (run(*a) for a in items)):
                outs.append(out)
                bar.update()
            return outs

        outs = solve_all([(i,) for i in range(len(batch.valid))])
        finish = lambda outs: dataclasses.replace(result.assemble(batch, outs, tau, single, accel, levelled),
                                                  limits=limits,
                                                  robot=robot, **result.spline_fields(batch, single))
        res = finish(outs)
        if dense_check is not None:
            outs, res = dense.repair(res, outs, solve_all, finish, single, dense_check, dense_tol, dense_rounds)
    finally:
        bar.close()
        if pool:
            pool.shutdown()
    for start in deferred:
        start()
    names = constraints.family_names(limits, robot is not None, jerk_sides, boundary_jerk)
    if not duals:
        return res, None
    moving = given.given or given.accelerating  # the floors' multipliers: 0 at rest
    return res, Duals(result.multipliers(batch, outs, tau, names, moving), batch)


retime.__doc__ = solve_batch.__doc__  # solve_batch is retime's work, with the duals for the sensitivity


def _solve_batched(items, screen, build, finish_one, backend, duals, end_state=lambda i, p: None, problems=None,
                   deadline=None):
    """Solves the items' problems, built together, in one call of a batched backend (e.g. `IpmBackend`); a path
    whose end state `end_state` refuses gets that status (the backend's solution of it is not read). `problems`:
    those of the items that `screen` passes, where the caller has built them already. `deadline` reaches the
    backend only where one is set (`IpmBackend.solve_batch`)."""
    outs = [screen(item[0]) for item in items]
    todo = [k for k, out in enumerate(outs) if out is None]
    if not todo:
        return outs
    try:
        problems = build([items[k] for k in todo]) if problems is None else problems
        sols = (backend.solve_batch(problems, duals=duals) if deadline is None else
                backend.solve_batch(problems, duals=duals, deadline=deadline))
    except Exception as e:  # the batch's failure is each path's status, not an exception out of retime
        for k in todo:
            outs[k] = None, Status.SOLVER_ERROR, f"solver failure: {type(e).__name__}: {e}"
        return outs
    for j, (k, sol) in enumerate(zip(todo, sols)):
        p = problems.take(j)
        outs[k] = end_state(items[k][0], p) or finish_one(items[k][0], p, sol)
    return outs


