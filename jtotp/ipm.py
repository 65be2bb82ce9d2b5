"""A batched interior-point backend in JAX: every path's subproblem solved by one jitted computation (CPU or GPU).

Each path's problem is the HiGHS backend's (`constraints.Problem`, from the same constraint definitions), packed into arrays of one
shape per batch. In x = sdot^2 on the nodes (x_0 = x_N = 0 fixed, or a moving end's x: `_with_ends`) every row is
centred on a node c,
lo <= g . (x_{c-1}, x_c, x_{c+1}) <= hi: second-order rows (acceleration, torque) touch two nodes, linearised
third-order rows (jerk, torque rate) three, bounds one. Rows are stored as row sets (one row per node, one set
per family, joint and side), coefficient-major (3, sets, N+1), so the node axis is the contiguous one. Each
subproblem min T(x) s.t. lo <= G x <= hi is solved by a primal-dual interior-point method (Mehrotra
predictor-corrector, with an Armijo backtracking on the barrier merit because T is far from quadratic near rest).
Its Newton system in x, Hessian of T (tridiagonal) plus G^T diag(z/s) G, is pentadiagonal: it is factorised by a
banded Cholesky in a `lax.scan` over the nodes, never as a dense N x N matrix. A fixed iteration budget with a
per-path mask keeps shapes static: nothing recompiles as paths finish.

Torque rows with sqrt terms (joint damping, a torque-speed slope: `constraints.Second.root`) are linearised by
`Second.linear`, at xmin in the jerk-free subproblem (exact at the slowest profile) and at xbar in the outer loop,
which then runs without third-order rows too.
Third-order rows use the globalised loop of `slp`: the jerk-free optimum x0 first (third-order rows off; solved
to slp.JERK_FREE_GAP where the outer loop follows: `_solve_tol`), then
the rows are linearised at the iterate xbar (the tangent of the convex mean step h: conservative), the
subproblem is solved from a strictly interior start, and an exact line search on the true time along [xbar, x]
gives the next feasible iterate (the first step from x0 is taken whole), until T stops improving by `tol`.
Lazy rows: at most two rows per node bind at these optima, so each subproblem keeps only a few rows per node of
least slack in its Newton systems (at xbar; in the jerk-free one at TOPP-RA's estimate, `reach`, which,
lifted to a uniform profile inside the rows, also starts it), swaps in
whatever the solution violates and re-solves; paths whose reduced problems do not settle are solved again with
every row. A Newton step costs about linearly in the rows kept.
The duals z of the last subproblem are the KKT multipliers that the sensitivity API needs. A path with no
strictly interior start (e.g. gravity beyond the torque limits) is INFEASIBLE; one that runs out of its budget
is MAX_ITER. With a moving start or end, or a given acceleration at one (`_with_ends`), no start is INFEASIBLE only
where TOPP-RA's backward pass proves it (`_initial`), else SOLVER_ERROR (NO_START): the starts there are heuristics
(`_interior_start`, `_blends`). The rows are `constraints.problem`'s in every case: a given acceleration enters
them only through the ramps' caps and floors on x_1 and x_{N-1} (`constraints.ramp_interval`), which the packed
bounds carry as they carry a moving end's.
The loops are flat: a path's phase (jerk-free, outer iteration, lazy round) is part of its state, and each
iteration steps every path of a vmapped chunk, which starts its next subproblem as soon as its last one ends
(nested loops under vmap would make every path wait for the slowest at each level). The subproblems come in
three sizes (jerk-free rows; `rows_per_node`, then LATER_ROWS lazy rows per node), one stage each, so a chunk
waits for its slowest path twice. On a CPU the chunks hold one path each and run one after another, up to
CPU_GROUP of them per call, in calls spread over threads; on a GPU the paths are vmapped in chunks of 1000
(GPU_CHUNK), the rows are packed there, and the Newton systems are solved by block cyclic reduction
(`_cr_factor`: log2 N levels of elementwise work instead of scans of N dependent steps; GPU_SOLVER).
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import functools
import threading
import time

import jax
import jax.numpy as jnp
import numpy as np

from . import _cache, _xla, constraints, reach, slp, timing

ARMIJO = 1e-4
RD_TOL = 1e-7  # dual residual, relative to the time gradient, at which a subproblem counts as solved
LOG2 = float(np.log(2.0))
ROUNDING = 1e-13  # relative rounding error of the merit (sums of a few thousand terms)
ROWS_PER_NODE = 8  # first third-order subproblem: rows per node in the Newton systems (0: all); see `_close`
LATER_ROWS = 4  # rows per node in the third-order subproblems after the first
JERK_FREE_ROWS = 4  # rows per node in the jerk-free subproblem, chosen at the estimate of `reach`, where
# that halves its row sets or more (with fewer, e.g. kinematic limits alone, the lazy rounds cost more)
LAZY_ROUNDS = 8  # re-solves with violated rows swapped in
VIOLATION = 1e-9  # relative slack below which an omitted row counts as violated
BATCHED = 1 / 32  # share of a chunk's paths whose subproblems end before they all move on (see `_stage`)
FIT_MIN = 0.3  # see `_interior_start`
NO_START = ("the interior-point backend found no strictly feasible start for this path's rows next to its moving "
            "or accelerating start or end (the path may still be feasible: backend='highs' needs no start); no "
            "profile kept")
NOT_STARTED = ("the interior-point backend did not start this path under the deadline (past it, or the program of "
               "its retry with every row not compiled); no profile kept")
DEADLINE_TASK = 4  # on a CPU, under a deadline: paths per call at most (a call started before it runs to its end)
REACH_SHARES = (0.5, 0.1)  # moving ends: the shares of `reach.jerk_free_estimate` that also start stage 0
STEPS = 30  # backtracking halvings from the largest step that keeps the slacks and duals positive
ROOT_FIELDS = ("self", "other", "lower", "upper", "up", "lo")  # a family with sqrt terms: its Second's arrays


def _root_sets(a) -> int:
    """Row sets per side of the families with sqrt terms in packed arrays (`pack`)."""
    return sum(a[f"root{at}_self"].shape[-1] for at in (0, 1) if f"root{at}_self" in a)


@dataclasses.dataclass(frozen=True)
class IpmBackend:
    """The paths of a batch by one jitted barrier method in JAX (CPU or GPU, float64).

    newton: Newton-step budget per barrier solve; outer: re-linearisations of the third-order rows;
    tol: relative accuracy of each barrier solve (m / t <= tol T) and of the outer loop's progress;
    rows_per_node: rows per node in the first third-order subproblem's Newton systems (0: all rows in every
    subproblem; the jerk-free one keeps at most JERK_FREE_ROWS, the later ones LATER_ROWS; see `_close`);
    chunk: paths vmapped together (None: 1 on a CPU, so that no path waits for the slowest of its chunk; GPU_CHUNK
    on a GPU); workers: CPU threads (None: all cores); unroll: node rows per loop iteration of the banded
    factorisation's scans (None: 1 on a CPU, GPU_UNROLL on a GPU); share: the share of a chunk's active paths
    whose subproblems end before they all move on (None: BATCHED on a CPU, GPU_SHARE on a GPU; see `_stage`);
    solver: "scan" (banded Cholesky in scans over the nodes) or "cr" (block cyclic reduction, parallel in the
    nodes) for the Newton systems (None: "scan" on a CPU, GPU_SOLVER on a GPU; see `_centre_step`).
    """

    newton: int = 200
    outer: int = 30
    tol: float = 1e-9
    rows_per_node: int = ROWS_PER_NODE
    chunk: int | None = None
    workers: int | None = None
    unroll: int | None = None
    share: float | None = None
    solver: str | None = None

    batched = True

    def solve_batch(self, problems: constraints.Problem, duals: bool = False, deadline: float | None = None) -> list:
        """One `slp.Solution` per path of a batched problem (`constraints.batch_problems`). On a CPU the paths are spread
        over `workers` threads (XLA releases the GIL). Paths whose reduced (lazy-row) problems did not settle are
        solved again with every row. `deadline` (`time.monotonic()` seconds): no call of the compiled program starts
        after it (on a CPU the calls then hold DEADLINE_TASK paths at most; on a GPU one call holds them all); the
        paths of the calls not started get no profile (`NOT_STARTED`, `Solution.timed_out`)."""
        packed = pack(problems)
        out = self.solve_packed(packed.arrays) if deadline is None else self.solve_packed(packed.arrays, deadline)
        return unpack(packed, out, problems, duals)

    def solve_packed(self, arrays: dict, deadline: float | None = None) -> dict:
        """The solver's raw outputs (numpy, per path) for packed arrays (`pack(problems).arrays`); chunk_steps and
        chunk_rounds are the loop trips of each path's chunk (see `_stage`); not_started (with a `deadline`): the
        paths whose call did not start before it (their other outputs zeros, or absent where no call started). Under
        a deadline the retry with every row runs only where its program is compiled (else its paths count as not
        started): its compilation would run past any budget."""
        # the deadline only where one is set: `_run`'s signature without it is what spies and stubs replace
        run = self._run if deadline is None else functools.partial(self._run, deadline=deadline)
        out = run(arrays, self.rows_per_node)
        unstarted = out.get("no_start", np.zeros_like(out["ok"]))  # moving ends: every row would not start it either
        late = out.get("not_started", np.zeros_like(out["ok"]))
        retry = np.flatnonzero(~out["ok"] & ~out["infeasible"] & ~unstarted & ~late)
        if self.rows_per_node and retry.size:
            subset = {k: v[retry] for k, v in arrays.items()}
            if deadline is not None and not self._compiled(subset, 0):
                out["not_started"][retry] = True
                return out
            again = run(subset, 0)
            for k in again:
                out[k][retry] = again[k]
        return out

    def _layout(self, arrays: dict, rows_per_node: int):
        """How the batch of packed arrays is called: the static options, the paths per call (padded to `rows`) and
        per task, and the threads. On a CPU a call holds a group of up to CPU_GROUP paths (one compiled shape for
        every batch size), a few calls per thread so that the threads end about together; on a GPU all paths."""
        cpu = jax.default_backend() == "cpu"
        b = len(arrays["delta"])
        n1 = arrays["cap"].shape[-1]
        retry = self.rows_per_node and not rows_per_node  # `solve_packed`'s second call, with every row
        # on a GPU the retries (few paths, a count that varies) come padded to a power of two: few compiled shapes
        chunk = (self.chunk or 1) if cpu else min(self.chunk or GPU_CHUNK, 1 << (b - 1).bit_length() if retry else b)
        workers = (self.workers or _cache.cpu_cores()) if cpu else 1
        unroll = self.unroll or (1 if cpu else GPU_UNROLL)
        share = self.share if self.share is not None else (None if cpu else GPU_SHARE)
        opts = dict(newton=self.newton, outer=self.outer, tol=self.tol, rows_per_node=rows_per_node, chunk=chunk,
                    unroll=min(unroll, n1), share=share, solver=self.solver or ("scan" if cpu else GPU_SOLVER))
        whole = lambda n: -(-n // chunk) * chunk
        rows = per_task = whole(b)
        if cpu:
            rows = whole(CPU_GROUP)
            per_task = min(rows, whole(-(-b // (TASKS_PER_WORKER * workers))))
        return opts, rows, per_task, workers

    def _first_call(self, arrays: dict, rows_per_node: int | None = None):
        """The arguments of the solver's first call on packed arrays (what its compiled program depends on)."""
        opts, rows, _, _ = self._layout(arrays, self.rows_per_node if rows_per_node is None else rows_per_node)
        return ({k: np.zeros((rows,) + v.shape[1:], v.dtype) for k, v in arrays.items()}, 1), opts

    def _compiled(self, arrays: dict, rows_per_node: int | None = None, tuned: bool = False) -> bool:
        """Whether the program of a call on packed arrays (with `rows_per_node`, default the first call's) is
        compiled, in memory or in jtotp's disk cache; with `tuned`, whether its tuned form is on disk."""
        with jax.enable_x64(True):  # as the solver runs: the program's inputs are float64
            args, opts = self._first_call(arrays, rows_per_node)
            return _solve.cached(*args, tuned=tuned, **opts)

    def ready(self, problems: constraints.Problem, tuned: bool = False) -> bool:
        """Whether the solver's program for these problems is compiled (in memory or in jtotp's disk cache); with
        `tuned`, whether its tuned form is in the disk cache."""
        return self._compiled(pack(problems).arrays, tuned=tuned)

    def compile_in_background(self, problems: constraints.Problem) -> bool:
        """Compiles the solver's tuned program for these problems into the disk cache in a detached low-priority
        process (`_cache.Program.compile_in_background`), with XLA's CPU while loops compiled whole there
        (`_xla.whole_loops`: faster, and slower to compile, than XLA's default)."""
        with jax.enable_x64(True):
            args, opts = self._first_call(pack(problems).arrays)
            return _solve.compile_in_background(*args, **opts)

    def _run(self, arrays: dict, rows_per_node: int, deadline: float | None = None) -> dict:
        b = len(arrays["delta"])
        opts, rows, per_task, workers = self._layout(arrays, rows_per_node)
        if deadline is not None and jax.default_backend() == "cpu":
            per_task = min(per_task, -(-DEADLINE_TASK // opts["chunk"]) * opts["chunk"])
        tasks = [np.arange(i, min(i + per_task, b)) for i in range(0, b, per_task)]

        def run(idx):
            if deadline is not None and time.monotonic() >= deadline:
                return None
            with jax.enable_x64(True):  # a thread-local setting
                # numpy: one transfer per call; a full group is a slice (the tasks are ranges), not a copy
                group = ({k: v[idx[0]:idx[-1] + 1] for k, v in arrays.items()} if len(idx) == rows else
                         _group(arrays, idx, rows, opts["chunk"]))
                out = _solve(group, len(idx), **opts)
                # on a CPU np.asarray reads each output in place (device_get's copies cost 0.1 ms per call); on
                # an accelerator device_get starts every copy before it waits for the first
                out = out if jax.default_backend() == "cpu" else jax.device_get(out)
                return {k: np.asarray(v)[:len(idx)] for k, v in out.items()}

        if len(tasks) == 1:  # one path or a small batch: no threads to start (a millisecond)
            outs = [run(tasks[0])]
        else:
            with concurrent.futures.ThreadPoolExecutor(min(workers, len(tasks))) as pool:
                outs = list(pool.map(run, tasks))
        if deadline is None:
            return {k: np.concatenate([o[k] for o in outs]) for k in outs[0]}
        done = next((o for o in outs if o is not None), None)
        if done is None:  # not one call started
            return dict(ok=np.zeros(b, bool), infeasible=np.zeros(b, bool), not_started=np.ones(b, bool))
        fill = lambda o, idx, k: o[k] if o is not None else np.zeros((len(idx),) + done[k].shape[1:], done[k].dtype)
        out = {k: np.concatenate([fill(o, idx, k) for o, idx in zip(outs, tasks)]) for k in done}
        out["not_started"] = np.concatenate([np.full(len(idx), o is None) for o, idx in zip(outs, tasks)])
        return out


_GROUPS = threading.local()  # per thread: the buffers of its last group of fewer paths than a call holds (`_group`)


def _group(arrays: dict, idx: np.ndarray, rows: int, chunk: int) -> dict:
    """The packed arrays' paths idx, fewer than `rows`, as the `rows` paths of one call. The solver reads only the
    chunks that hold the first len(idx) paths (`_solve_chunks`): their other rows are copies of the last path, and
    the rest is left as the buffers hold it, kept per thread for the last shape and overwritten in place (on a
    CPU they then reach the solver without a copy; one path's group of 32 built by indexing took about 1 ms at
    N = 100, measured ad hoc in session 28)."""
    key = (rows,) + tuple((k, v.shape[1:], v.dtype.str) for k, v in arrays.items())
    held = getattr(_GROUPS, "held", None)
    if held is None or held[0] != key:
        held = _GROUPS.held = key, {k: np.zeros((rows,) + v.shape[1:], v.dtype) for k, v in arrays.items()}
    read = -(-len(idx) // chunk) * chunk
    fill = np.concatenate([idx, np.full(read - len(idx), idx[-1])])
    for k, v in arrays.items():
        held[1][k][:read] = v[fill]
    return held[1]


@dataclasses.dataclass(frozen=True)
class Packed:
    arrays: dict  # numpy (B, ...) arrays
    layout: tuple  # per family: (kind "second"/"third", slice of its row sets (one per joint), joints J)


def pack(problems: constraints.Problem, device: bool | None = None) -> Packed:
    """The rows of a batched problem (arrays (B, ...)) as row sets centred on the nodes: a row set holds one row
    per node c = 0..N, with coefficients on (x_{c-1}, x_c, x_{c+1}) (x_{-1} = x_{N+1} = 0), one set per family
    and joint, stored coefficient-major, (B, 3, sets, N+1), so that the node axis is the contiguous one.
    Second-order rows at node k are centred at k; third-order row k (nodes k..k+2) at k + 1 (c = 0 and N are
    padding, with no bounds). On an accelerator (device None: not a CPU; or device=True) the arrays are moved
    there as they are and rearranged there (`_pack_on_device`: the same values, jax arrays); on a CPU in numpy.
    A family with sqrt terms (`constraints.Second.root`) is kept as its Second's arrays (B, N+1, J), grouped by
    its root node (`Second.at`), for `_rows` to linearise (`Second.linear`) at each subproblem's point; such
    batches are packed in numpy. Moving ends (`Problem.ends`, `x_floor`) add the arrays of `_with_ends`."""
    roots = any(f.root is not None for f in problems.second)
    if (device if device is not None else jax.default_backend() != "cpu") and not roots:
        return _with_ends(_pack_on_device(problems), problems)
    b, n1 = problems.x_cap.shape
    nodes_last = lambda v: np.moveaxis(v, 1, -1)  # (B, N+1, ...) -> (B, ..., N+1)
    def pad(v, fill):  # one node of `fill` on each side of axis 1 (np.pad took 0.1 ms a call)
        edge = np.full(v.shape[:1] + (1,) + v.shape[2:], fill)
        return np.concatenate([edge, v, edge], axis=1)
    layout, sets = [], 0
    a2, lo2, hi2, c3, o3, lo3, hi3 = ([] for _ in range(7))
    root = {at: {k: [] for k in ROOT_FIELDS} for at in (0, 1)}
    for f in problems.second:
        J = f.self_.shape[-1]
        if f.root is not None:  # its sets follow the third-order ones (see `_rows`); at 0 first, then at 1
            group = root[f.at]
            for k, v in zip(ROOT_FIELDS, (f.self_, f.other, f.lower, f.upper) + tuple(f.root)):
                group[k].append(np.broadcast_to(v, f.self_.shape))
            layout.append(("root", f.at, J))
            continue
        layout.append(("second", slice(sets, sets + J), J))
        sets += J
        coef = np.zeros((b, 3, J, n1))
        coef[:, 1] = nodes_last(f.self_)
        other = nodes_last(f.other)
        coef[:, 2, :, :-1] = other[..., :-1]
        coef[:, 0, :, -1] = other[..., -1]  # node N: `other` multiplies x_{N-1}
        a2.append(coef)
        lo2.append(nodes_last(np.broadcast_to(f.lower, f.self_.shape)))
        hi2.append(nodes_last(np.broadcast_to(f.upper, f.self_.shape)))
    sets3 = 0
    for f in problems.third:
        J = f.offset.shape[-1]
        layout.append(("third", slice(sets3, sets3 + J), J))
        sets3 += J
        c3.append(np.moveaxis(pad(f.coef, 0.0), 1, -1))  # (B, N+1, 3, J) -> (B, 3, J, N+1)
        o3.append(nodes_last(pad(f.offset, 0.0)))
        lo3.append(nodes_last(pad(np.broadcast_to(f.lower, f.offset.shape), -np.inf)))
        hi3.append(nodes_last(pad(np.broadcast_to(f.upper, f.offset.shape), np.inf)))
    cat = lambda parts, axis, shape: np.concatenate(parts, axis=axis) if parts else np.zeros((b,) + shape)
    arrays = dict(delta=np.broadcast_to(problems.delta, (b, n1 - 1)).copy(), cap=np.array(problems.x_cap),
                  a2=cat(a2, 2, (3, 0, n1)), lo2=cat(lo2, 1, (0, n1)), hi2=cat(hi2, 1, (0, n1)),
                  c3=cat(c3, 2, (3, 0, n1)), o3=cat(o3, 1, (0, n1)), lo3=cat(lo3, 1, (0, n1)),
                  hi3=cat(hi3, 1, (0, n1)))
    for at, group in root.items():
        if group["self"]:
            arrays.update({f"root{at}_{k}": np.concatenate(v, axis=-1) for k, v in group.items()})
    # the root families' sets, in `_rows`' order: at 0 then at 1, each family's J columns in turn
    offset, order = 0, []
    for at in (0, 1):
        for i, entry in enumerate(layout):
            if entry[0] == "root" and entry[1] == at:
                order.append((i, slice(offset, offset + entry[2])))
                offset += entry[2]
    layout = list(layout)
    for i, sl in order:
        layout[i] = ("root", sl, layout[i][2])
    return _with_ends(Packed(arrays, tuple(layout)), problems)


def _with_ends(packed: Packed, problems: constraints.Problem) -> Packed:
    """With moving ends (`Problem.ends`, some path's x_0 or x_N fixed above 0), the packed arrays also hold
    "ends" (B, 2), those fixed values (0 for an end at rest), and "floor" (B, N+1), the lower bounds on x next to
    them (`Problem.x_floor`). The fixed values stay in the profile x at nodes 0 and N, which every step keeps
    (their direction is 0): the rows' terms in them, the first and last segments' times and the mean steps'
    tangents are then those of the fixed states, with no copy of the rows. With given accelerations
    (`Problem.accel`) also "accel" (B, 2), the ends' u_0, u_N: the rows hold them already (the ramps' caps and
    floors), the interior start reads them (`_blends`). Without these arrays (every path from rest to rest) the
    solver's program is the one it was, and without "accel" the one of moving ends."""
    if problems.ends is None and problems.x_floor is None:
        return packed
    b, n1 = np.shape(problems.x_cap)
    ends = np.zeros((b, 2)) if problems.ends is None else np.broadcast_to(np.asarray(problems.ends, np.float64), (b, 2))
    floor = np.zeros((b, n1)) if problems.x_floor is None else np.broadcast_to(np.asarray(problems.x_floor), (b, n1))
    extra = {} if problems.accel is None else {"accel": np.array(np.broadcast_to(np.asarray(problems.accel,
                                                                                           np.float64), (b, 2)))}
    return Packed({**packed.arrays, "ends": np.array(ends), "floor": np.array(floor), **extra}, packed.layout)


def _pack_on_device(problems: constraints.Problem) -> Packed:
    """`pack` with the rearranging on the device: each family's arrays go there once, as they are (no host copies
    beyond the transfer's), and one jitted function makes the row sets."""
    b, n1 = problems.x_cap.shape
    layout, sets, sets3 = [], 0, 0
    for f in problems.second:
        J = f.self_.shape[-1]
        layout.append(("second", slice(sets, sets + J), J))
        sets += J
    for f in problems.third:
        J = f.offset.shape[-1]
        layout.append(("third", slice(sets3, sets3 + J), J))
        sets3 += J
    put = lambda v, shape: jax.device_put(np.broadcast_to(v, shape) if np.shape(v) != shape else v)
    with jax.enable_x64(True):
        second = tuple((put(f.self_, f.self_.shape), put(f.other, f.self_.shape), put(f.lower, f.self_.shape),
                        put(f.upper, f.self_.shape)) for f in problems.second)
        third = tuple((put(f.coef, f.coef.shape), put(f.offset, f.offset.shape), put(f.lower, f.offset.shape),
                       put(f.upper, f.offset.shape)) for f in problems.third)
        arrays = _pack_jit(np.asarray(problems.delta, np.float64), jax.device_put(np.asarray(problems.x_cap)),
                           second, third, b=b, n1=n1)
    return Packed(arrays, tuple(layout))


@functools.partial(jax.jit, static_argnames=("b", "n1"))
def _pack_jit(delta, cap, second, third, b, n1):
    nodes_last = lambda v: jnp.moveaxis(v, 1, -1)
    pad = lambda v, fill: jnp.pad(v, [(0, 0), (1, 1)] + [(0, 0)] * (v.ndim - 2), constant_values=fill)
    a2, lo2, hi2, c3, o3, lo3, hi3 = ([] for _ in range(7))
    for self_, other, lower, upper in second:
        other = nodes_last(other)
        zero = jnp.zeros_like(other[..., :1])
        a2.append(jnp.stack([jnp.concatenate([jnp.zeros_like(other[..., :-1]), other[..., -1:]], axis=-1),
                             nodes_last(self_), jnp.concatenate([other[..., :-1], zero], axis=-1)], axis=1))
        lo2.append(nodes_last(lower))
        hi2.append(nodes_last(upper))
    for coef, offset, lower, upper in third:
        c3.append(jnp.moveaxis(pad(coef, 0.0), 1, -1))
        o3.append(nodes_last(pad(offset, 0.0)))
        lo3.append(nodes_last(pad(lower, -jnp.inf)))
        hi3.append(nodes_last(pad(upper, jnp.inf)))
    cat = lambda parts, axis, shape: jnp.concatenate(parts, axis=axis) if parts else jnp.zeros((b,) + shape)
    return dict(delta=jnp.broadcast_to(delta, (b, n1 - 1)), cap=cap, a2=cat(a2, 2, (3, 0, n1)),
                lo2=cat(lo2, 1, (0, n1)), hi2=cat(hi2, 1, (0, n1)), c3=cat(c3, 2, (3, 0, n1)),
                o3=cat(o3, 1, (0, n1)), lo3=cat(lo3, 1, (0, n1)), hi3=cat(hi3, 1, (0, n1)))


def unpack(packed: Packed, out: dict, problems: constraints.Problem, duals: bool) -> list:
    sols = []
    for i in range(len(problems.x_cap)):
        if "not_started" in out and out["not_started"][i]:  # past the deadline before its call
            sols.append(slp.Solution(x=np.zeros(problems.n + 1), lp_status=str(slp.LPStatus.ERROR), converged=False,
                                     iterations=0, gap=np.inf, feasible=False, counted="Newton steps",
                                     timed_out=True, message=NOT_STARTED))
            continue
        if "no_start" in out and out["no_start"][i]:  # moving ends: not known to be infeasible
            sols.append(slp.Solution(x=np.zeros(problems.n + 1), lp_status=str(slp.LPStatus.ERROR), converged=False,
                                     iterations=int(out["newton"][i]), gap=np.inf, feasible=False,
                                     counted="Newton steps", message=NO_START))
            continue
        status = str(slp.LPStatus.INFEASIBLE if out["infeasible"][i] else slp.LPStatus.OPTIMAL)
        mult = None
        if duals and out["ok"][i]:
            cap = np.zeros(problems.n + 1)
            cap[1:-1] = out["mu_cap"][i][1:-1]
            second, third = [], []
            for kind, sets, _ in packed.layout:
                if kind in ("second", "root"):
                    mu = out["mu2" if kind == "second" else "mu_root"][i]
                    up, lo = mu[0][sets], mu[1][sets]  # (J, N+1)
                    second.append((up.T.copy(), lo.T.copy()))
                else:
                    up, lo = out["mu3"][i][0][sets], out["mu3"][i][1][sets]
                    third.append((up.T[1:-1].copy(), lo.T[1:-1].copy()))
            floor = None
            if "mu_floor" in out:  # the lower side of the bounds, where a floor next to a moving end is the bound
                floor = np.where(np.asarray(problems.x_floor[i]) > 0, out["mu_floor"][i], 0.0)
                floor[[0, -1]] = 0.0
            mult = slp.Duals(cap=cap, second=tuple(second), third=tuple(third), floor=floor)
        sols.append(slp.Solution(x=out["x"][i], lp_status=status, converged=bool(out["ok"][i]),
                                 iterations=int(out["newton"][i]), gap=float(out["gap"][i]),
                                 feasible=not out["infeasible"][i], duals=mult, counted="Newton steps"))
    return sols


# ---- one path (vmapped below) ---------------------------------------------------------------------------------

def _time_derivatives(x, delta):
    """Gradient (N+1,) and tridiagonal Hessian (diag (N+1,), off (N,)) of T; zero at the fixed end nodes."""
    r = jnp.sqrt(jnp.maximum(x, 1e-300))
    s = r[:-1] + r[1:]
    lead, trail = -delta / (s**2 * r[:-1]), -delta / (s**2 * r[1:])
    grad = jnp.zeros_like(x).at[:-1].add(lead).at[1:].add(trail)
    d_lead = delta / (s**3 * r[:-1] ** 2) + delta / (2 * s**2 * r[:-1] ** 3)
    d_trail = delta / (s**3 * r[1:] ** 2) + delta / (2 * s**2 * r[1:] ** 3)
    diag = jnp.zeros_like(x).at[:-1].add(d_lead).at[1:].add(d_trail)
    off = delta / (s**3 * r[:-1] * r[1:])
    return _fix_ends(grad), _fix_ends(diag, 1.0), off.at[0].set(0.0).at[-1].set(0.0)


def _fold(op, v):
    """op over the leading axis of v by elementwise ops. XLA's CPU reductions of these shapes run as scalar loops
    (measured: about 1 ns per float64 entry for a sum, 3 ns for a min), elementwise ops vectorise (0.1-0.3 ns)."""
    return functools.reduce(op, list(v))


def _total(v):
    """The sum of all entries of v (..., N+1), the leading axes folded elementwise first."""
    return jnp.sum(_fold(jnp.add, v.reshape(-1, v.shape[-1])))


def _least(v):
    """The min of all entries of v (..., N+1), the leading axes folded elementwise first."""
    return jnp.min(_fold(jnp.minimum, v.reshape(-1, v.shape[-1])))


def _log_total(v, live):
    """sum log v over the live entries, and a bound on sum |log v| (for the merit's rounding error). The logs
    of the products of the mantissas: one log per node instead of one per entry (a float64 log costs 8 ns).
    Mantissa and exponent come from the bits (v is clamped to normal numbers): `jnp.frexp`'s handling of zeros,
    subnormals and infinities made these sums most of a Newton step's work."""
    bits = jax.lax.bitcast_convert_type(jnp.where(live, jnp.maximum(v, 1e-300), 1.0), jnp.int64)
    e = (bits >> 52) - 1022  # v = m 2^e with m in [0.5, 1)
    m = jax.lax.bitcast_convert_type((bits & (2**52 - 1)) | (1022 << 52), jnp.float64).reshape(-1, v.shape[-1])
    total = jnp.sum(jnp.log(_fold(jnp.multiply, m))) + LOG2 * _total(e)  # each product >= 2^-rows, no underflow
    return total, LOG2 * _total(jnp.where(live, jnp.abs(e) + 1, 0))  # |log v| <= (|e| + 1) log 2


def _fix_ends(v, value=0.0):
    return v.at[0].set(value).at[-1].set(value)


def _neighbours(x):
    """(x_{c-1}, x_c, x_{c+1}) for every node c, (3, N+1), with zeros beyond the ends."""
    z = jnp.zeros(1)
    return jnp.stack([jnp.concatenate([z, x[:-1]]), x, jnp.concatenate([x[1:], z])])


def _apply(G, x):
    """The row values G x of every row set: (S, N+1) for G (3, S, N+1)."""
    nb = _neighbours(x)
    return G[0] * nb[0] + G[1] * nb[1] + G[2] * nb[2]


def _apply_t(G, v):
    """G^T v (N+1,) for row weights v (S, N+1): each node's (left, centre, right) parts go to c-1, c, c+1."""
    t = _fold(jnp.add, jnp.moveaxis(G * v[None], 1, 0))
    z = jnp.zeros(1)
    return t[1] + jnp.concatenate([t[0, 1:], z]) + jnp.concatenate([z, t[2, :-1]])


def _mean_step_tangent(xbar, delta):
    """h(xbar) and its partials on (x_{c-1}, x_c, x_{c+1}), centred at c = 1..N-1: (N+1,), (3, N+1), padded."""
    h = timing.mean_steps(timing.segment_times(xbar, delta))
    grad = timing.mean_step_partials(*timing.segment_time_partials(xbar, delta)).T
    one, three = jnp.ones(1), jnp.zeros((3, 1))
    return jnp.concatenate([one, h, one]), jnp.concatenate([three, grad, three], axis=1)


def _second_sets(self_, other):
    """A Second's coefficients (N+1, J) as row sets (3, J, N+1) centred at the nodes (node N: `other` on x_{N-1})."""
    self_, other = self_.T, other.T
    zero = jnp.zeros_like(other[:, :1])
    return jnp.stack([jnp.concatenate([jnp.zeros_like(other[:, :-1]), other[:, -1:]], axis=-1), self_,
                      jnp.concatenate([other[:, :-1], zero], axis=-1)])


def _root_rows(a, xbar, xmin):
    """The families with sqrt terms linearised at xbar (`constraints.Second.linear`; None: at xmin, where the
    tangents are exact at the slowest profile), as one-sided row sets: the upper sides' (3, Sr, N+1), then the
    lower sides'; each with (lo, hi) (Sr, N+1)."""
    point = xmin if xbar is None else xbar
    if xbar is None and "ends" in a:
        point = xmin + _fixed(a)  # the fixed ends' terms at their values
    halves = []
    for at in (0, 1):
        if f"root{at}_self" in a:
            f = constraints.Second(*(a[f"root{at}_{k}"] for k in ROOT_FIELDS[:4]), root=(a[f"root{at}_up"],
                                   a[f"root{at}_lo"]), at=at, cap=a["cap"])
            halves.append(f.linear(point, xmin))
    out = []
    for side in (0, 1):
        G = jnp.concatenate([_second_sets(h[side].self_, h[side].other) for h in halves], axis=1)
        lo = jnp.concatenate([h[side].lower.T for h in halves])
        hi = jnp.concatenate([h[side].upper.T for h in halves])
        out.append((G, lo, hi))
    return out


def _rows(a, xbar, third_on, xmin):
    """All rows lo <= G x <= hi at the linearisation point xbar as row sets, G (3, S, N+1), lo and hi (S, N+1)
    (an infinite side is no row): the second-order rows (two-sided), the linearised third-order rows (an upper
    and a lower set per joint, whose coefficients differ through the tangent of h), the families with sqrt
    terms (an upper and a lower set per joint, linearised at xbar, or at xmin in the jerk-free subproblem:
    `_root_rows`), and last the bounds xmin <= x <= cap of the interior nodes."""
    n1 = a["cap"].shape[0]
    inner = (jnp.arange(n1) > 0) & (jnp.arange(n1) < n1 - 1)
    unit = jnp.zeros((3, 1, n1)).at[1].set(1.0)
    G, lo, hi = [a["a2"]], [a["lo2"]], [a["hi2"]]
    if third_on and a["c3"].shape[1]:
        h, dh = _mean_step_tangent(xbar, a["delta"])
        const = h - jnp.sum(dh * _neighbours(xbar), axis=0)  # tangent: h ~ const + dh . x
        # upper: c3.x + o3 <= U (const + dh.x);  lower: c3.x + o3 >= L (const + dh.x)
        fu, fl = jnp.isfinite(a["hi3"]), jnp.isfinite(a["lo3"])  # a joint may be limited on one side only
        hi3, lo3 = jnp.where(fu, a["hi3"], 0.0), jnp.where(fl, a["lo3"], 0.0)
        none = jnp.full_like(hi3, jnp.inf)
        G += [a["c3"] - hi3[None] * dh[:, None], a["c3"] - lo3[None] * dh[:, None]]
        lo += [-none, jnp.where(fl, lo3 * const - a["o3"], -jnp.inf)]
        hi += [jnp.where(fu, hi3 * const - a["o3"], jnp.inf), none]
    if _root_sets(a):
        for g, l, h in _root_rows(a, xbar, xmin):
            G.append(g), lo.append(l), hi.append(h)
    G.append(unit)
    lo.append(jnp.where(inner, xmin, -jnp.inf)[None])
    hi.append(jnp.where(inner & jnp.isfinite(a["cap"]), a["cap"], jnp.inf)[None])
    return jnp.concatenate(G, axis=1), jnp.concatenate(lo), jnp.concatenate(hi)


def _slacks(G, lo, hi, x, absent=1.0):
    """Slacks (2, S, N+1) of the upper and the lower side of every row (`absent` where a side is no row)."""
    gx = _apply(G, x)
    return jnp.where(jnp.isfinite(jnp.stack([hi, lo])), jnp.stack([hi - gx, gx - lo]), absent)


def _strictly_inside(x, G, lo, hi):
    return jnp.all(_slacks(G, lo, hi, x) > 0)


def _band_factor(diag, off1, off2, rhs, unroll=1):
    """Banded Cholesky factor L (rows: L[i,i], L[i,i-1], L[i,i-2]) of a symmetric positive-definite pentadiagonal
    matrix (diag (n,), off1[i] = H[i,i+1] (n-1,), off2[i] = H[i,i+2] (n-2,)), by a scan over the rows, and in
    the same scan the forward substitution L z = rhs (n,) of one right-hand side (a scan fewer per Newton step).
    `unroll`: rows per iteration of the scan's loop (`lax.scan`'s; the same arithmetic)."""
    o1 = jnp.concatenate([jnp.zeros(1), off1])  # o1[i] = H[i, i-1]
    o2 = jnp.concatenate([jnp.zeros(2), off2])  # o2[i] = H[i, i-2]

    def row(carry, h):
        (l11, l10), l00, (z1, z2) = carry  # previous row: L[i-1,i-1], L[i-1,i-2]; L[i-2,i-2]; z[i-1], z[i-2]
        d, a1, a2, r = h
        c2 = a2 / l00
        c1 = (a1 - c2 * l10) / l11
        c0 = jnp.sqrt(jnp.maximum(d - c1**2 - c2**2, 1e-300))
        z = _substitute(c0, c1, c2, r, z1, z2)
        return ((c0, c1), l11, (z, z1)), (c0, c1, c2, z)

    zero = jnp.zeros(())
    *factor, z = jax.lax.scan(row, ((1.0, 0.0), 1.0, (zero, zero)), (diag, o1, o2, rhs), unroll=unroll)[1]
    return tuple(factor), z


def _band_apply(factor, rhs, unroll=1):
    """Solves L L^T y = rhs (n,) by forward and backward substitution scans."""
    return _band_back(factor, _band_forward(factor, rhs, unroll), unroll)


def _substitute(c0, c1, c2, r, z1, z2):
    """One row of a banded substitution: z_i from row i's coefficients and the two values before it."""
    return (r - c1 * z1 - c2 * z2) / c0


def _band_forward(factor, rhs, unroll=1):
    """Solves L z = rhs by a scan."""
    def forward(carry, r):
        z1, z2 = carry
        z = _substitute(*r, z1, z2)
        return (z, z1), z

    zero = jnp.zeros(())
    return jax.lax.scan(forward, (zero, zero), (*factor, rhs), unroll=unroll)[1]


def _band_back(factor, z, unroll=1):
    """Solves L^T y = z by a reverse scan."""
    l0, l1, l2 = factor
    zero = jnp.zeros(())
    l1n = jnp.concatenate([l1[1:], jnp.zeros(1)])  # L[i+1, i]
    l2n = jnp.concatenate([l2[2:], jnp.zeros(2)])  # L[i+2, i]

    def backward(carry, r):
        y1, y2 = carry
        y = _substitute(*r, y1, y2)
        return (y, y1), y

    _, y = jax.lax.scan(backward, (zero, zero), (l0, l1n, l2n, z), reverse=True, unroll=unroll)
    return y


# ---- the same solve by block cyclic reduction (parallel in N: log2 N levels instead of a scan over the nodes) ----
# The pentadiagonal matrix is block tridiagonal in 2 x 2 blocks (nodes 2k, 2k+1); each level eliminates the even
# blocks, whose neighbours are odd, and leaves a block tridiagonal system in the odd ones (their Schur complement,
# symmetric positive definite again): Gaussian elimination in an odd-even order, without pivoting, as stable as
# the Cholesky factorisation of that permuted matrix. 2 x 2 blocks are tuples of arrays (elementwise arithmetic):
# symmetric (a, b, c) = [[a, b], [b, c]], general (m00, m01, m10, m11), vectors (v0, v1).

def _chol2(A):
    a, b, c = A
    l0 = jnp.sqrt(jnp.maximum(a, 1e-300))
    l1 = b / l0
    return l0, l1, jnp.sqrt(jnp.maximum(c - l1**2, 1e-300))


def _solve2(L, v):
    l0, l1, l2 = L
    u0 = v[0] / l0
    x1 = (v[1] - l1 * u0) / l2 / l2
    return (u0 - l1 * x1) / l0, x1


def _solve2m(L, M):
    (a, c), (b, d) = _solve2(L, (M[0], M[2])), _solve2(L, (M[1], M[3]))
    return a, b, c, d


def _mm(X, Y):
    return (X[0] * Y[0] + X[1] * Y[2], X[0] * Y[1] + X[1] * Y[3], X[2] * Y[0] + X[3] * Y[2],
            X[2] * Y[1] + X[3] * Y[3])


def _mv(X, v):
    return X[0] * v[0] + X[1] * v[1], X[2] * v[0] + X[3] * v[1]


def _tr(X):
    return X[0], X[2], X[1], X[3]


def _shift(v, by):
    """v moved by one place towards higher (by=1) or lower (by=-1) indices, zero-filled."""
    z = jnp.zeros((1,) + v.shape[1:], v.dtype)
    return jnp.concatenate([z, v[:-1]]) if by > 0 else jnp.concatenate([v[1:], z])


def _cr_factor(diag, off1, off2):
    """The levels of a block cyclic reduction of the matrix of `_band_factor` (n rows), padded with identity rows
    to 2p rows, p a power of two; each level (Le, P, Q, Be, Bo) for `_cr_solve`, and the last 1 x 1 block's
    factor."""
    n = diag.shape[0]
    p = 1 << (-(-n // 2) - 1).bit_length()
    pad = lambda v, fill: jnp.concatenate([v, jnp.full(2 * p - v.shape[0], fill)])
    d, e, f = pad(diag, 1.0), pad(off1, 0.0), pad(off2, 0.0)
    A = (d[0::2], e[0::2], d[1::2])
    B = (f[0::2], jnp.zeros(p), e[1::2], f[1::2])  # H[block k, block k+1]; the last one is zero
    levels = []
    while len(A[0]) > 1:
        Ae, Ao = tuple(v[0::2] for v in A), tuple(v[1::2] for v in A)
        Be, Bo = tuple(v[0::2] for v in B), tuple(v[1::2] for v in B)
        Le = _chol2(Ae)
        P = _solve2m(Le, Be)  # Ae^-1 B_{2m} (the coupling to odd block 2m+1)
        Q = _solve2m(Le, _tr(tuple(_shift(v, 1) for v in Bo)))  # Ae^-1 B_{2m-1}^T (to odd block 2m-1)
        left = _mm(_tr(Be), P)
        right = _mm(Bo, tuple(_shift(v, -1) for v in Q))
        S = tuple(o - l - r for o, l, r in zip((Ao[0], Ao[1], Ao[1], Ao[2]), left, right))
        A = (S[0], 0.5 * (S[1] + S[2]), S[3])
        B = tuple(-v for v in _mm(Bo, tuple(_shift(v, -1) for v in P)))
        levels.append((Le, P, Q, Be, Bo))
    return tuple(levels), _chol2(A)


def _cr_solve(factor, rhs):
    """Solves H y = rhs (n,) with the levels of `_cr_factor`."""
    levels, last = factor
    n = rhs.shape[0]
    p = 2 * len(levels[0][0][0]) if levels else 1
    r = jnp.concatenate([rhs, jnp.zeros(2 * p - n)])
    r = (r[0::2], r[1::2])
    ys = []
    for Le, P, Q, Be, Bo in levels:
        re, ro = tuple(v[0::2] for v in r), tuple(v[1::2] for v in r)
        y = _solve2(Le, re)
        left, right = _mv(_tr(Be), y), _mv(Bo, tuple(_shift(v, -1) for v in y))
        r = tuple(o - lv - rv for o, lv, rv in zip(ro, left, right))
        ys.append(y)
    x = _solve2(last, r)
    for (Le, P, Q, Be, Bo), y in zip(reversed(levels), reversed(ys)):
        mine, prev = _mv(P, x), _mv(Q, tuple(_shift(v, 1) for v in x))
        xe = tuple(yv - a - b for yv, a, b in zip(y, mine, prev))
        x = tuple(jnp.stack([u, v], axis=-1).reshape(-1) for u, v in zip(xe, x))
    return jnp.stack(x, axis=-1).reshape(-1)[:n]


def _cr_band_solve(diag, off1, off2, rhs):
    """`_band_apply(_band_factor(...)[0], rhs)` by block cyclic reduction (see `_cr_factor`)."""
    return _cr_solve(_cr_factor(diag, off1, off2), rhs)


PAIRS = ((1, 1), (0, 0), (2, 2), (1, 2), (0, 1), (0, 2))  # the products of G's parts in the Newton matrix


def _subproblem(G, lo, hi):
    """A subproblem's rows lo <= G x <= hi with the products of G's parts that its Newton matrices need (fixed
    during its solve)."""
    return dict(G=G, lo=lo, hi=hi, prods=jnp.stack([G[i] * G[j] for i, j in PAIRS]))


def _live(sub):
    return jnp.isfinite(jnp.stack([sub["hi"], sub["lo"]]))


def _gt(G, v):
    """G_rows^T v for duals or weights v (2, S, N+1): the lower side's rows are -G."""
    return _apply_t(G, v[0] - v[1])


def _centre_start(sub, x, delta):
    """The interior-point state at a strictly interior x: slacks s, duals z (2, S, N+1) with s z = T / m."""
    live = _live(sub)
    s = _slacks(sub["G"], sub["lo"], sub["hi"], x)
    z = jnp.where(live, jnp.sum(timing.segment_times(x, delta)) / jnp.sum(live) / s, 0.0)
    gT = _time_derivatives(x, delta)[0]
    return dict(x=x, s=s, z=z, gT=gT, rd=_fix_ends(gT + _gt(sub["G"], z)), logs=_log_total(s, live),
                k=jnp.asarray(0), done=jnp.asarray(False), primal=jnp.asarray(False))


def _centre_step(sub, c, delta, tol, unroll=1, solver="scan"):
    """One primal-dual interior-point step (Mehrotra predictor-corrector) on min T(x) s.t. lo <= G x <= hi. Each
    row set has an upper and a lower side, with slacks and duals (2, S, N+1); both sides share G, so the Newton
    matrix needs G's products once per set, weighted by the sum of both sides' z / s. `done` is set when the
    complementarity s.z is below tol T and the dual residual is small; a done state is returned unchanged.
    solver: the Newton systems' banded Cholesky in scans over the nodes ("scan", `unroll` rows per loop
    iteration) or block cyclic reduction ("cr", `_cr_factor`: parallel in the nodes)."""
    G = sub["G"]
    live = _live(sub)
    m = _total(live.astype(int))
    x, s, z, gT, rd, done, primal = (c[k] for k in ("x", "s", "z", "gT", "rd", "done", "primal"))
    ds_of = lambda d: (lambda gd: jnp.where(live, jnp.stack([-gd, gd]), 0.0))(_apply(G, d))

    def factorise(z, rhs):
        """The banded Cholesky factor of the Newton matrix in x at (x, s, z), H_T + G^T diag(w) G, and the forward
        substitution of rhs."""
        _, dT, oT = _time_derivatives(x, delta)
        w = _fold(jnp.add, jnp.where(live, z / s, 0.0))
        g11, g00, g22, g12, g01, g02 = _fold(jnp.add, jnp.moveaxis(sub["prods"] * w[None], 1, 0))
        zero = jnp.zeros(1)
        diag = _fix_ends(dT + g11 + jnp.concatenate([g00[1:], zero]) + jnp.concatenate([zero, g22[:-1]]), 1.0)
        off1 = (oT + g12[:-1] + g01[1:]).at[0].set(0.0).at[-1].set(0.0)
        off2 = g02[1:-1].at[0].set(0.0).at[-1].set(0.0)
        if solver == "cr":
            return _cr_factor(diag, off1, off2), rhs
        return _band_factor(diag, off1, off2, rhs, unroll)

    rhs_of = lambda rd, rc: _fix_ends(-rd - _gt(G, jnp.where(live, rc / s, 0.0)))

    def directions(dx, z, rc):
        """(dx, ds, dz) for the complementarity target rc (2, S, N+1), at primal-feasible (x, s), from dx."""
        dx = _fix_ends(dx)
        ds = ds_of(dx)
        return dx, ds, jnp.where(live, (rc - z * ds) / s, 0.0)

    def max_step(v, dv):
        return _least(jnp.where(live & (dv < 0), -v / jnp.where(dv < 0, dv, -1.0), jnp.inf))

    mu = _total(jnp.where(live, s * z, 0.0)) / m
    # after a step that did not descend the merit, a primal barrier Newton step (duals z = mu / (2 s)),
    # which always does; otherwise Mehrotra's predictor and corrector
    z1 = jnp.where(primal, jnp.where(live, 0.5 * mu / s, 0.0), z)
    rd1 = jax.lax.cond(primal, lambda: _fix_ends(gT + _gt(G, z1)), lambda: rd)  # a branch when not vmapped
    rc1 = jnp.where(primal, 0.0, -s * z)
    factor, forward = factorise(z1, rhs_of(rd1, rc1))
    back = _cr_solve if solver == "cr" else lambda f, v: _band_back(f, v, unroll)
    apply = _cr_solve if solver == "cr" else lambda f, v: _band_apply(f, v, unroll)
    dx1, ds1, dz1 = directions(back(factor, forward), z1, rc1)
    a_aff = jnp.minimum(1.0, jnp.minimum(max_step(s, ds1), max_step(z, dz1)))
    mu_aff = _total(jnp.where(live, (s + a_aff * ds1) * (z + a_aff * dz1), 0.0)) / m
    sigma = (mu_aff / mu) ** 3
    rc2 = -s * z - ds1 * dz1 + sigma * mu
    dx2, ds2, dz2 = directions(apply(factor, rhs_of(rd, rc2)), z, rc2)
    pick = lambda u, v: jnp.where(primal, u, v)
    dx, ds, dz, zb = pick(dx1, dx2), pick(ds1, ds2), pick(dz1, dz2), pick(z1, z)
    target = pick(0.5 * mu, sigma * mu)
    alpha = jnp.minimum(1.0, 0.995 * jnp.minimum(max_step(s, ds), max_step(zb, dz)))
    # T is far from quadratic near rest: backtrack on the merit T - target sum log s (Armijo)
    def merit(al):  # and the log sums at s + al ds, which the next step's merit starts from
        logs = _log_total(s + al * ds, live)
        return jnp.sum(timing.segment_times(x + al * dx, delta)) - target * logs[0], logs

    slope = jnp.dot(gT, dx) - target * _total(jnp.where(live, ds / s, 0.0))
    t0, (logs0, logs0_abs) = jnp.sum(timing.segment_times(x, delta)), c["logs"]
    f0 = t0 - target * logs0
    # a direction that does not descend the merit gets no step (backtracking would halve it STEPS times for
    # nothing); the next step is then a primal one
    alpha = jnp.where(slope < 0, alpha, 0.0)
    # merit changes below its rounding error count as descent: near the optimum they are noise, and
    # backtracking on noise would cost every path in the batch up to STEPS merit evaluations per step
    noise = ROUNDING * (t0 + target * logs0_abs)
    worse = lambda ls: ~(ls[1] <= f0 + ARMIJO * ls[0] * jnp.minimum(slope, 0.0) + noise) & (ls[3] < STEPS)
    alpha, _, logs_n, _ = jax.lax.while_loop(worse, lambda ls: (ls[0] * 0.5, *merit(ls[0] * 0.5), ls[3] + 1),
                                             (alpha, *merit(alpha), 0))
    x_n, s_n, z_n = x + alpha * dx, jnp.where(live, s + alpha * ds, 1.0), jnp.where(live, zb + alpha * dz, 0.0)
    T = jnp.sum(timing.segment_times(x_n, delta))
    gT_n = _time_derivatives(x_n, delta)[0]
    rd_n = _fix_ends(gT_n + _gt(G, z_n))
    finished = (_total(jnp.where(live, s_n * z_n, 0.0)) <= tol * T) & (
        jnp.max(jnp.abs(rd_n)) <= RD_TOL * jnp.maximum(1.0, jnp.max(jnp.abs(gT_n))))
    # past full accuracy the Newton systems lose precision: never step into NaN, stop where we are
    broken = ~(jnp.isfinite(T) & jnp.all(jnp.isfinite(z_n)))
    freeze = done | broken
    keep = lambda old, new: jnp.where(freeze, old, new)
    return dict(x=keep(x, x_n), s=keep(s, s_n), z=keep(z, z_n), gT=keep(gT, gT_n), rd=keep(rd, rd_n),
                logs=jax.tree_util.tree_map(keep, c["logs"], logs_n), k=c["k"] + jnp.where(done, 0, 1),
                done=done | finished | broken, primal=(slope >= 0) | (alpha < 1e-8))


def _centre_converged(sub, c, delta, tol):
    """Whether a stopped solve converged: complementarity and dual residual small at its final iterate."""
    live = _live(sub)
    T = jnp.sum(timing.segment_times(c["x"], delta))
    return c["done"] & (jnp.sum(jnp.where(live, c["s"] * c["z"], 0.0)) <= 10 * tol * T) & (
        jnp.max(jnp.abs(c["rd"])) <= 10 * RD_TOL * jnp.maximum(1.0, jnp.max(jnp.abs(c["gT"]))))


def _relative_slack(G, lo, hi, x):
    """Each row set's smaller slack at x, relative to the magnitude of its terms (S, N+1); negative: violated."""
    scale = _fold(jnp.add, jnp.abs(G) * jnp.abs(_neighbours(x))[:, None])
    return _fold(jnp.minimum, _slacks(G, lo, hi, x, jnp.inf)) / jnp.maximum(scale, 1e-300)


def _select(G, lo, hi, x, k):
    """The k row sets per node (k, N+1) with the smallest relative slack at x, the bounds (last set) left out."""
    r = _relative_slack(G[:, :-1], lo[:-1], hi[:-1], x)
    # each set's rank at its node by pairwise comparisons (ties: the lower set first, as `top_k` orders them),
    # then the set of each rank < k: a fifth of the time of XLA's CPU top_k, which took two Newton steps' time
    j = jnp.arange(r.shape[0])[:, None, None]
    before = (r[:, None] < r[None]) | ((r[:, None] == r[None]) & (j < j.transpose(1, 0, 2)))  # [j, i]: j first
    rank = jnp.sum(before, axis=0, dtype=jnp.int32)
    return jnp.sum(j * (rank[:, None] == jnp.arange(k)[:, None]), axis=0)


def _gather(G, lo, hi, sel):
    """The rows chosen by sel (k, N+1), node by node, followed by the bounds: (3, k+1, N+1), (k+1, N+1) x 2."""
    take = lambda v: jnp.take_along_axis(v, sel, axis=0)
    return (jnp.concatenate([jax.vmap(take)(G), G[:, -1:]], axis=1),
            jnp.concatenate([take(lo), lo[-1:]]), jnp.concatenate([take(hi), hi[-1:]]))


def _scatter(z, sel, n_sets):
    """Duals (2, k+1, N+1) of gathered rows back onto all row sets (2, n_sets, N+1); omitted rows get 0."""
    cols = jnp.arange(sel.shape[1])[None]
    full = jnp.zeros((2, n_sets, sel.shape[1])).at[:, sel, cols].set(z[:, :-1])
    return full.at[:, -1].set(z[:, -1])


FIT_SHARES = np.array([0.5])  # moving ends: where in its interval of lambda a scaled base starts (`_interior_start`)
CENTRAL = 1e-4  # moving ends: the relative slack that a start keeps where it can (`_interior_start`)
BLENDS = (0.0, 0.0625, 0.125, 0.25, 0.5)  # moving ends: lengths (shares of the path) of `_blends`


def _blends(a):
    """Profiles that leave a moving end at its own speed: for each length d of BLENDS, a weight w (N+1,)
    rising from 0 at each moving end (smoothstep in s over d of the path; d = 0, or an end at rest: 1 inside)
    and the held part
    (1 - w_start) x_0 + (1 - w_end) x_N, so that held + lambda w base holds each end's speed near it and runs
    at lambda times a base's inside: scaled down, its rows leave the end smoothly (third-order rows too), where
    the base's own interior scaled about the ends brakes within one segment. (W, N+1) each.

    With given end accelerations ("accel": u_0, u_N) the held part leaves each end with its own acceleration
    too: x_0 (x_N) is replaced by `_turn`'s curve, which leaves it with x's slope 2 u_0 in s (arrives with
    2 u_N) and turns that slope to 0 as fast as a share of the ramp's jerk allows, for each share of TURNS: (T W,
    N+1) each. (The constant x_0 left the end at u = 0: next to an end that accelerates the ramp's interval on
    x_1, around x_0 + 2 Delta_0 u_0, excludes it.) An end that accelerates from rest is moving here: its weight
    rises from 0 too."""
    s = jnp.concatenate([jnp.zeros(1), jnp.cumsum(a["delta"])])
    t = s / s[-1]
    d = jnp.asarray(BLENDS)[:, None]
    step = lambda u: (lambda c: c * c * (3 - 2 * c))(jnp.clip(u, 0.0, 1.0))
    rise = lambda u: jnp.where(d > 0, step(u / jnp.where(d > 0, d, 1.0)), jnp.where(u > 0, 1.0, 0.0))
    e0, en = a["ends"][0], a["ends"][1]  # an end at rest keeps the base's own start (weight 1 inside)
    inside = lambda u: jnp.where(u > 0, 1.0, 0.0)
    if "accel" not in a:
        w_start = jnp.where(e0 > 0, rise(t[None]), inside(t[None]))
        w_end = jnp.where(en > 0, rise(1 - t[None]), inside(1 - t[None]))
        held = (1 - w_start) * e0 + (1 - w_end) * en
        return held, w_start * w_end
    u0, un = a["accel"][0], a["accel"][1]
    w_start = jnp.where((e0 > 0) | (u0 != 0), rise(t[None]), inside(t[None]))
    w_end = jnp.where((en > 0) | (un != 0), rise(1 - t[None]), inside(1 - t[None]))
    turns = jnp.asarray(TURNS)[:, None, None]  # (T, 1, 1): each blend with each turn
    start = _turn(e0, u0, s, a["delta"][0], a["floor"][1], a["cap"][1], turns)
    end = _turn(en, -un, s[-1] - s, a["delta"][-1], a["floor"][-2], a["cap"][-2], turns)
    held = (1 - w_start[None]) * start + (1 - w_end[None]) * end
    return held.reshape(-1, len(t)), jnp.broadcast_to(w_start * w_end, held.shape).reshape(-1, len(t))


TURNS = (0.5, 0.25, 0.125)  # given end accelerations: shares of the ramp's interval that `_turn` takes
# (each a candidate: on the split path of tests/test_boundary.py, resampled to 201 nodes, 0.5 alone left two
# joins without a start that 0.25 started, and 0.1 alone one of them)


def _turn(x_e, u, r, step, floor, cap, share):
    """x at the distances r (N+1,) in s from an end in state (x_e, u) (u: half x's slope in r going away from
    the end: u_0 at the start, -u_N at the end) that leaves the end with that slope and turns it to 0 at a
    constant rate over a length r1: x_e + 2 u (r - r^2 / (2 r1)) up to r1, then constant; for each `share`
    (T, 1, 1): (T, 1, N+1). The rate comes from the ramp's interval (floor, cap) on x at the node next to the
    end (r = step; `constraints.ramp_interval`), which lies about the root a = x_e + 2 u step and is as wide as
    the jerk of the ramp allows: the turn puts that node `share` of the way from a to the interval's end on the
    turn's side, u step^2 / r1 = share (a - floor) where u > 0 (below a), share (cap - a) where u < 0 (above).
    Where u < 0, x falls by |u| r1: r1 is cut to (1 - share / 2) x_e / |u| (above rest, a faster turn than the
    ramp's: `_interior_start` checks every candidate against the rows). Where u = 0, or without such room (no
    third-order ramp), x_e + 2 u r (x_e at u = 0: the blends of a moving end)."""
    root = x_e + 2 * u * step
    room = jnp.where(u > 0, root - floor, cap - root)
    ok = (u != 0) & (room > 0) & jnp.isfinite(room)
    r1 = jnp.where(ok, jnp.abs(u) * step * step / (share * jnp.where(ok, room, 1.0)), jnp.inf)
    r1 = jnp.where(u < 0, jnp.minimum(r1, (1 - share / 2) * x_e / jnp.where(u < 0, -u, 1.0)), r1)
    c = jnp.minimum(r, r1)
    return x_e + 2 * u * (c - c * c / (2 * jnp.where(jnp.isfinite(r1), r1, 1.0)) * jnp.isfinite(r1))


def _affine_fit(G, lo, hi, fixed, free):
    """The open interval (low, high) of lambda with lo < G (fixed + lambda free) < hi for every row (empty: low
    >= high): the rows are affine in lambda."""
    a, b = _apply(G, fixed), _apply(G, free)
    pos, neg = b > 0, b < 0
    sb = jnp.where(pos | neg, b, 1.0)
    inside = (lo < a) & (a < hi)  # a row that lambda does not move holds for all or for none
    low = jnp.where(pos, (lo - a) / sb, jnp.where(neg, (hi - a) / sb, jnp.where(inside, -jnp.inf, jnp.inf)))
    high = jnp.where(pos, (hi - a) / sb, jnp.where(neg, (lo - a) / sb, jnp.where(inside, jnp.inf, -jnp.inf)))
    return jnp.stack([jnp.max(_fold(jnp.maximum, low)), jnp.min(_fold(jnp.minimum, high))])


def _interior_start(bases, G, lo, hi, a, xmin, lifted=None, extra=None):
    """A strictly interior point: the fastest of theta * base (each base (m, N+1); theta = 0.99, 0.9, 0.5) and a
    ladder of uniform profiles c * min(cap) (c = 0.5^j, j = 1..39) that satisfy every row strictly; found=False
    if none does. (A start at 0.5^j x0 for larger j stalled a torque-rate-limited solve at the boundary of its
    rows.) The rows are linear in c, so the ladder is checked only from the first rung below the largest c that
    they allow: the rungs above it fail, and those below are slower. Profiles `lifted` (m', N+1) join the bases
    raised to that first rung and to the next, max(profile, rung), and scaled into the rows where they leave
    them (dropped where that takes less than FIT_MIN of them): an estimate of the optimum with dips to the floor
    is no start (its solves broke down), lifted it is a good one. (Scaling every base so, x0 in the first
    third-order subproblem too, saved more steps, but 3 of 64 kinematic paths at N = 2000 then ran out of
    Newton steps.)

    With moving ends (x_0 or x_N fixed above 0, or a given acceleration at an end: `_moving`) the rows are
    affine, not linear, in a scale of the interior: a profile scaled down brakes from a moving end within one
    segment, and no uniform profile leaves it. For those paths only (the others' start is the one above, bit
    for bit) the candidates are also, for each base (the uniform profile and the lifted ones included) and each
    blend of `_blends`, held + lambda w base (held: the moving ends' x near them, or a curve that leaves an end
    with its given acceleration; w rising from 0 there), lambda FIT_SHARES of the way up from the smallest to
    the largest lambda in [0, 1] that keeps every row strict (an interval: the rows are affine in lambda;
    `_affine_fit`), and the profiles `extra` (m'', N+1) as they are (stage 0: TOPP-RA's passes part of the way
    up, `reach.jerk_free_estimate`); the fastest of those that keep CENTRAL of every row as slack, else the
    fastest strict one. (The fastest alone, lambda 0.99 of its interval, was often within rounding of a row
    near the end, whose solve then broke down or ran out of Newton steps on the jerk-limited line of
    tests/test_boundary.py.)"""
    cap = a["cap"]
    n1 = bases.shape[1]
    inner = (jnp.arange(n1) > 0) & (jnp.arange(n1) < n1 - 1)
    uniform = jnp.where(inner, jnp.min(jnp.where(inner, cap, jnp.inf)), 0.0)
    uniform = jnp.where(jnp.isfinite(uniform), uniform, jnp.where(inner, 1.0, 0.0))
    largest = lambda b: constraints.power_cap(_apply(G, b).ravel(), lo.ravel(), hi.ravel(), 1.0)  # c: lo < c G b < hi
    c_max = largest(uniform)
    first = jnp.clip(jnp.floor(-jnp.log2(jnp.maximum(c_max, 1e-300))) + 1, 1, 36)  # 0.5^first < c_max
    free = jnp.concatenate([bases, uniform[None]])  # moving ends: what is scaled about the ends (see below)
    if lifted is not None:
        rungs = (0.5 ** (first + jnp.arange(2)))[:, None, None] * uniform
        lifted = jnp.maximum(lifted[None], rungs).reshape(-1, n1)
        free = jnp.concatenate([free, lifted])
        # a lifted profile that the rows do not allow is scaled down to the largest multiple that they do (they
        # are linear in the scale), unless that is below FIT_MIN of it: then it is too far off to be a good start
        fit = jax.vmap(largest)(lifted)
        scale = jnp.where(fit >= 1, 1.0, jnp.where(fit >= FIT_MIN, fit, 0.0))
        bases = jnp.concatenate([bases, scale[:, None] * lifted])
    theta = jnp.array([0.99, 0.9, 0.5])
    cands = jnp.concatenate([(theta[:, None, None] * bases[None]).reshape(-1, n1),
                             (0.5 ** (first + jnp.arange(4)))[:, None] * uniform[None]])
    cands = jnp.where(inner, jnp.maximum(cands, xmin * 1.5), 0.0)
    ok = jax.vmap(lambda y: _strictly_inside(y, G, lo, hi))(cands)
    if "ends" in a:
        fixed = _fixed(a)
        moving = _moving(a)
        rest = jnp.where(inner, cands, fixed)  # the candidates above at the fixed ends (the same where at rest)
        held, weight = _blends(a)  # (W, N+1) each: held = fixed where the weight is 1 at the ends, w = 1 inside
        base = (weight[:, None] * jnp.where(inner, free, 0.0)[None]).reshape(-1, n1)  # (W m, N+1)
        held = jnp.repeat(held, free.shape[0], axis=0)
        fits = jax.vmap(lambda f, d: _affine_fit(G, lo, hi, f, d))(held, base)  # (W m, 2)
        low, high = jnp.maximum(fits[:, 0], 0.0), jnp.minimum(fits[:, 1], 1.0)
        lam = low[None] + FIT_SHARES[:, None] * (high - low)[None]  # (F, W m)
        scaled = (held[None] + lam[..., None] * base[None]).reshape(-1, n1)
        more = scaled if extra is None else jnp.concatenate([scaled, jnp.where(inner, extra, fixed)])
        good = jax.vmap(lambda y: _strictly_inside(y, G, lo, hi))(more) & moving
        cands = jnp.concatenate([jnp.where(moving, rest, cands), more])
        ok = jnp.concatenate([jnp.where(moving, jax.vmap(lambda y: _strictly_inside(y, G, lo, hi))(rest), ok), good])
        # a start within rounding of a row (lambda's interval can be that narrow) broke its solve: where some
        # candidate keeps CENTRAL of every row's terms as slack, the fastest of those
        central = jax.vmap(lambda y: jnp.min(_relative_slack(G, lo, hi, y)) >= CENTRAL)(cands)
        ok = jnp.where(moving & jnp.any(ok & central), ok & central, ok)
    times = jnp.where(ok, jax.vmap(lambda y: jnp.sum(timing.segment_times(y, a["delta"])))(cands), jnp.inf)
    return cands[jnp.argmin(times)], jnp.any(ok)


def _line_search(xbar, xnew, delta):
    """argmin over [xbar, xnew] of the true time (convex along it): Newton's method on the slope, safeguarded by
    the bracket that the slope's signs keep (a bisection step where Newton's leaves it), until Newton's step or
    the bracket is below 1e-13 (at most 60 steps, the bisection's bound)."""
    d = xnew - xbar

    def derivatives(al):
        g, diag, off = _time_derivatives(xbar + al * d, delta)
        return jnp.dot(g, d), jnp.dot(diag * d, d) + 2 * jnp.dot(off, d[:-1] * d[1:])

    def body(c):
        lo, hi, al, g, h, _, k = c
        newton = al - g / h
        al_n = jnp.where((newton > lo) & (newton < hi), newton, 0.5 * (lo + hi))
        g_n, h_n = derivatives(al_n)
        lo, hi = jnp.where(g_n < 0, al_n, lo), jnp.where(g_n < 0, hi, al_n)
        return lo, hi, al_n, g_n, h_n, jnp.abs(al_n - al), k + 1

    more = lambda c: (c[5] > 1e-13) & (c[1] - c[0] > 1e-13) & (c[3] != 0) & (c[6] < 60)
    (g0, _), (g1, h1) = derivatives(0.0), derivatives(1.0)
    inside = (g0 < 0) & (g1 > 0)
    alpha = jax.lax.while_loop(more, body, (0.0, 1.0, 1.0, g1, h1, jnp.where(inside, 1.0, 0.0), 0))[2]
    alpha = jnp.where(g1 <= 0, 1.0, jnp.where(g0 >= 0, 0.0, alpha))
    return xbar + alpha * d


def _true_feasible(x, a, rtol=1e-9):
    """Do the true (nonlinear) third-order rows hold at x (second-order rows are exact in every model)?"""
    one = jnp.ones(1)
    h = jnp.concatenate([one, timing.mean_steps(timing.segment_times(x, a["delta"])), one])
    v = _apply(a["c3"], x) + a["o3"]
    lo, hi = a["lo3"] * h, a["hi3"] * h
    # each side against its own bound: a one-sided row (jerk=(-inf, j)) is checked on its finite side
    over = jnp.where(jnp.isfinite(hi), v - hi > rtol * jnp.abs(hi), False)
    under = jnp.where(jnp.isfinite(lo), lo - v > rtol * jnp.abs(lo), False)
    return ~jnp.any(over | under)


@dataclasses.dataclass(frozen=True)
class _Plan:
    """Static sizes of one batch's solve: row sets (second-order S2, third-order S3 per side, all S), and the
    lazy rows per node of the jerk-free subproblem, of the first third-order one and of the later ones (0: all
    rows)."""

    s2: int
    s3: int
    sr: int
    full: int
    first: int
    rows: int
    later: int

    @classmethod
    def of(cls, a, rows_per_node):
        s2, s3, sr = a["a2"].shape[-2], a["c3"].shape[-2], _root_sets(a)
        full = s2 + 2 * s3 + 2 * sr + 1
        first = min(rows_per_node, JERK_FREE_ROWS) if rows_per_node and 2 * JERK_FREE_ROWS <= s2 else 0
        rows = rows_per_node if (s3 or sr) and rows_per_node and rows_per_node < full - 1 else 0
        return cls(s2, s3, sr, full, first, rows, min(rows, LATER_ROWS))

    @property
    def outer(self) -> bool:
        """Whether rows are re-linearised at the iterates (third-order rows, sqrt terms): the outer loop runs."""
        return bool(self.s3 or self.sr)


def _xmin(a):
    """The interior's smallest x (as `slp._x_min`): min(X_MIN, cap / 2), raised to the floor next to a moving
    end; 0 at the end nodes (which `constraints.Second.linear` reads as fixed)."""
    n1 = a["cap"].shape[0]
    inner = (jnp.arange(n1) > 0) & (jnp.arange(n1) < n1 - 1)
    low = jnp.minimum(slp.X_MIN, 0.5 * a["cap"])
    if "floor" in a:
        low = jnp.maximum(low, a["floor"])
    return jnp.where(inner, low, 0.0)


def _fixed(a):
    """The fixed end states as a profile (N+1,): x_0, x_N of moving ends (0 at rest), 0 inside."""
    n1 = a["cap"].shape[0]
    if "ends" not in a:
        return jnp.zeros(n1)
    return jnp.zeros(n1).at[0].set(a["ends"][0]).at[-1].set(a["ends"][1])


def _moving(a):
    """Whether a path has a moving end, or one with a given acceleration other than zero (a static False without
    the "ends" array)."""
    if "accel" in a:
        return jnp.any(a["ends"] > 0) | jnp.any(a["accel"] != 0)
    return jnp.any(a["ends"] > 0) if "ends" in a else False


def _initial(a, plan):
    """A path's outer state before its first subproblem (phase 0: the jerk-free optimum)."""
    n1 = a["cap"].shape[0]
    zero, no = jnp.asarray(0), jnp.asarray(False)
    y = jnp.zeros(n1)
    if plan.first:  # where the jerk-free subproblem chooses its lazy rows (see `_open`)
        y = reach.jerk_free_estimate(a["a2"], a["lo2"], a["hi2"], a["cap"], _xmin(a), a.get("ends"))
        y = jnp.where(jnp.all(jnp.isfinite(y)), y, jnp.where(jnp.isfinite(a["cap"]), 0.25 * a["cap"], 1.0))
        if "ends" in a:
            inner = (jnp.arange(n1) > 0) & (jnp.arange(n1) < n1 - 1)
            y = jnp.where(inner, y, _fixed(a))
    st = dict(phase=zero, xbar=_fixed(a) if "ends" in a else jnp.zeros(n1), y=y, feas=no, it=zero, steps=zero, ok=no,
              infeasible=no, again=no, t_old=jnp.asarray(jnp.inf), rnd=zero, mu2=jnp.zeros((2, plan.s2, n1)),
              mu3=jnp.zeros((2, plan.s3, n1)), mu_root=jnp.zeros((2, plan.sr, n1)), mu_cap=jnp.zeros(n1))
    if "floor" in a:
        st["mu_floor"] = jnp.zeros(n1)
    if "ends" in a:  # K_0 of TOPP-RA's backward pass: a moving start outside it proves the rows infeasible
        _, (low, up) = reach.jerk_free_estimate(a["a2"], a["lo2"], a["hi2"], a["cap"], _xmin(a), a["ends"],
                                                start_set=True)
        e0 = a["ends"][0]
        st["reachable"] = (low <= e0 + 1e-9 * jnp.abs(e0)) & (e0 <= up + 1e-9 * jnp.abs(up))
        st["no_start"] = no
    return st


def _open(a, st, plan, stage, k):
    """A path's next subproblem and its interior-point state: in stage 0 the jerk-free rows; later the
    third-order rows linearised at xbar (the tangent of the convex h: conservative). With lazy rows (`k` > 0),
    the k per node of least slack at a point: xbar (stage 0: the estimate of `reach`, which, lifted, is also a
    start), or, re-solving, the last solution y, which then warms the start."""
    xmin, n1 = _xmin(a), a["cap"].shape[0]
    sel, lifted, extra = jnp.zeros((1, n1), jnp.int32), None, None
    if "ends" in a:  # moving ends: TOPP-RA's passes, part of the way up each node's interval, also start it
        extra = jnp.stack([reach.jerk_free_estimate(a["a2"], a["lo2"], a["hi2"], a["cap"], xmin, a["ends"], share)
                           for share in REACH_SHARES]) if stage == 0 else None
    if stage == 0:
        G, lo, hi = _rows(a, None, False, xmin)
        bases = jnp.where(st["again"], st["y"], 0.0)[None]
        point = st["y"]  # re-solving: the last solution; first: the estimate of `_initial`
        if plan.first:  # the estimate, lifted, as a start (re-solving: the ladder's rungs again, no new start)
            lifted = jnp.where(st["again"], 0.0, st["y"])[None]
    else:
        G, lo, hi = _rows(a, st["xbar"], True, xmin)
        point = jnp.where(st["again"], st["y"], st["xbar"])
        bases = jnp.stack([point, st["xbar"]])
    if k:
        sel = _select(G, lo, hi, point, k)
        G, lo, hi = _gather(G, lo, hi, sel)
    y0, found = _interior_start(bases, G, lo, hi, a, xmin, lifted, extra)
    sub = {**_subproblem(G, lo, hi), "sel": sel}
    return sub, _centre_start(sub, y0, a["delta"]), found


def _close(a, st, sub, c, found, plan, stage, outer, tol):
    """A path's outer state after its subproblem ended. A lazy solution that violates an omitted row is solved
    again with it swapped in (at most LAZY_ROUNDS times; a reduced problem is a relaxation, so a clean solution
    is the full problem's). Stage 0 then hands x0 to the globalised loop of the third-order rows (or, without
    them, finishes). Later: an exact line search on the true time along [xbar, y] gives the next feasible
    iterate (the first step from x0 is taken whole), until T stops improving by `tol`. Phase 2: done."""
    delta = a["delta"]
    y, z = c["x"], c["z"]
    done = _centre_converged(sub, c, delta, _solve_tol(plan, stage, tol)) & found
    s2, s3, sr = plan.s2, plan.s3, plan.sr
    r0 = s2 + (2 * s3 if stage else 0)  # the sqrt families' sets follow the third-order ones (none in stage 0)
    roots = lambda z: jnp.stack([z[0, r0:r0 + sr], z[1, r0 + sr:r0 + 2 * sr]])
    st = {**st, "y": y, "steps": st["steps"] + c["k"]}
    again = jnp.asarray(False)
    if plan.first if stage == 0 else plan.rows:
        G, lo, hi = _rows(a, None if stage == 0 else st["xbar"], stage > 0, _xmin(a))
        clean = jnp.all(_relative_slack(G, lo, hi, y) >= -VIOLATION)
        z = _scatter(z, sub["sel"], G.shape[1])
        again = ~clean & found & (st["rnd"] < LAZY_ROUNDS - 1)
        done = done & clean
    retry = {**st, "again": jnp.asarray(True), "rnd": st["rnd"] + 1}
    if stage == 0:
        st.update(xbar=y, infeasible=~found, mu2=z[:, :s2], mu_root=roots(z), mu_cap=z[0, -1],
                  again=jnp.asarray(False), rnd=jnp.asarray(0))
        if "no_start" in st:  # moving ends: no start is infeasibility only where K_0 proves it (`_initial`)
            unknown = ~found & _moving(a) & st["reachable"]
            st.update(infeasible=~found & ~unknown, no_start=unknown)
        if "mu_floor" in st:
            st["mu_floor"] = z[1, -1]
        if not plan.outer:  # the jerk-free optimum is the answer
            return _where(again, retry, {**st, "phase": jnp.asarray(2), "ok": done})
        final = ~done | (outer == 0)
        return _where(again, retry, {**st, "phase": jnp.where(final, 2, 1), "feas": _true_feasible(y, a),
                                     "ok": done & (outer > 0)})
    xbar, feas = st["xbar"], st["feas"]
    x_next = jnp.where(feas, _line_search(xbar, y, delta), y)
    t_new = jnp.sum(timing.segment_times(x_next, delta))
    stop = ~found | ~done | (feas & ((st["t_old"] - t_new) / t_new <= tol))
    it = st["it"] + 1
    final = ~again & (stop | (it >= outer))
    ok = st["ok"] & done & found & jnp.where(final, (feas | found) & (it < outer), True)
    moved = {**st, "xbar": jnp.where(found, x_next, xbar), "feas": feas | found, "it": it, "ok": ok,
             "infeasible": st["infeasible"] | (~found & ~feas & ~jnp.asarray(_moving(a))) if "ends" in a else
             st["infeasible"] | (~found & ~feas), "t_old": t_new, "rnd": jnp.asarray(0),
             "again": jnp.asarray(False), "phase": jnp.where(final, 2, 1)}
    moved.update(mu2=z[:, :s2], mu_cap=z[0, -1], mu3=jnp.stack([z[0, s2:s2 + s3], z[1, s2 + s3:s2 + 2 * s3]]),
                 mu_root=roots(z))
    if "mu_floor" in st:
        moved["mu_floor"] = z[1, -1]
    if "no_start" in st:  # a moving path whose first third-order subproblem has no start: not known infeasible
        moved["no_start"] = st["no_start"] | (~found & ~feas & _moving(a))
    return _where(again, retry, moved)


def _where(mask, new, old):
    """new where mask else old, over matching pytrees (mask broadcast over each leaf's trailing axes)."""
    return jax.tree_util.tree_map(
        lambda u, v: jnp.where(jnp.reshape(mask, jnp.shape(mask) + (1,) * (jnp.ndim(u) - jnp.ndim(mask))), u, v),
        new, old)


def _over_paths(f, size):
    """f mapped over the leading (path) axis of its arguments: `jax.vmap(f)`, or for a chunk of one path f itself on
    the squeezed arrays (on a CPU, a vmapped batch of one made a Newton step take 1.7-1.8x as long)."""
    if size != 1:
        return jax.vmap(f)
    lead = lambda tree: jax.tree_util.tree_map(lambda v: v[None], tree)
    return lambda *args: lead(f(*jax.tree_util.tree_map(lambda v: v[0], args)))


def _solve_tol(plan, stage, tol):
    """A subproblem's accuracy: the jerk-free one, when the outer loop follows, to slp.JERK_FREE_GAP (its
    optimum only starts that loop, which converges to `tol`), every other to `tol`."""
    return jnp.maximum(tol, slp.JERK_FREE_GAP) if stage == 0 and plan.outer else tol


def _stage(arrays, st, plan, stage, newton, outer, tol, unroll=1, share=None, solver="scan"):
    """Runs one stage for every path of arrays (B, ...): 0 the jerk-free solve, 1 the first outer iteration of
    the third-order rows, 2 the later ones (their subproblems differ in size: few rows per node later). Within a
    stage every iteration steps every path, and a path starts its next subproblem (lazy round or outer
    iteration) as soon as its last one ends: no path waits for another's nested loops, only for the slowest at
    the stage's end. `share`: BATCHED (read when tracing) unless given; `unroll`, `solver`: see `_centre_step`.
    Also returns the chunk's loop trips: Newton-step iterations (each steps every path) and subproblem rounds
    (each opens and closes them; on an accelerator each trip is a latency, whatever the paths' own counts)."""
    share = BATCHED if share is None else share
    k = (plan.first, plan.rows, plan.later)[stage]
    active = {0: lambda st: st["phase"] == 0, 1: lambda st: (st["phase"] == 1) & (st["it"] == 0),
              2: lambda st: st["phase"] == 1}[stage]  # without lazy rows there is no stage 1 (see `_flat`)
    vmap = functools.partial(_over_paths, size=arrays["delta"].shape[0])
    open_ = vmap(lambda a, st: _open(a, st, plan, stage, k))
    close = vmap(lambda a, st, sub, c, found: _close(a, st, sub, c, found, plan, stage, outer, tol))
    step = vmap(lambda sub, c, d: _centre_step(sub, c, d, _solve_tol(plan, stage, tol), unroll, solver))
    # the subproblems' arrays before the first opening, which the loop's body does (one traced opening per stage)
    blank = jax.tree_util.tree_map(lambda v: jnp.zeros(v.shape, v.dtype), jax.eval_shape(open_, arrays, st))

    def body(carry):
        st, sub, c, found, reopen, trips, rounds = carry
        # a real branch (its predicate is the chunk's): skipped where the paths that ended all left the stage
        sub, c, found = jax.lax.cond(jnp.any(reopen), lambda: _where(reopen, open_(arrays, st), (sub, c, found)),
                                     lambda: (sub, c, found))
        c = {**c, "done": c["done"] | ~active(st)}
        ended = lambda c: active(st) & (c["done"] | (c["k"] >= newton) | ~found)
        # Newton steps in a tight loop until a share (BATCHED) of the active paths (at least one) has ended its
        # subproblem; those wait, frozen, and then all move on at once
        enough = jnp.maximum(1, (share * jnp.sum(active(st))).astype(int))
        c, trips = jax.lax.while_loop(
            lambda ct: (jnp.sum(ended(ct[0])) < enough) & ~jnp.all(ended(ct[0]) | ~active(st)),
            lambda ct: (_where(ended(ct[0]), ct[0], step(sub, ct[0], arrays["delta"])), ct[1] + 1), (c, trips))
        end = ended(c)
        st = _where(end, close(arrays, st, sub, c, found), st)
        return st, sub, c, found, end & active(st), trips, rounds + 1

    zero = jnp.asarray(0, jnp.int32)
    st, *_, trips, rounds = jax.lax.while_loop(lambda carry: jnp.any(active(carry[0])), body,
                                               (st, *blank, active(st), zero, zero))
    return st, trips, rounds


def _flat(arrays, newton, outer, tol, rows_per_node, run=True, unroll=1, share=None, solver="scan"):
    """Every path of arrays (B, ...): the jerk-free optimum, then the globalised loop of the third-order rows.
    run=False: the outputs of the initial state, whose shapes the stages keep (cheap to trace, for sizing)."""
    plan = _Plan.of(arrays, rows_per_node)
    st = _over_paths(lambda a: _initial(a, plan), arrays["delta"].shape[0])(arrays)
    stages = ((0, 1, 2) if plan.rows else (0, 2)) if plan.outer else (0,)
    trips = rounds = jnp.asarray(0, jnp.int32)
    for stage in stages if run else ():
        st, t, r = _stage(arrays, st, plan, stage, newton, outer, tol, unroll, share, solver)
        trips, rounds = trips + t, rounds + r
    n1, b = arrays["cap"].shape[-1], arrays["cap"].shape[0]
    inner = (jnp.arange(n1) > 0) & (jnp.arange(n1) < n1 - 1)
    fixed = 0.0
    if "ends" in arrays:
        fixed = jnp.zeros((b, n1)).at[:, 0].set(arrays["ends"][:, 0]).at[:, -1].set(arrays["ends"][:, 1])
    out = dict(x=jnp.where(inner, st["xbar"], fixed), ok=st["ok"], infeasible=st["infeasible"],
               newton=st["steps"], outer=st["it"], gap=jnp.where(st["ok"], tol, jnp.inf), mu2=st["mu2"],
               mu3=st["mu3"], mu_root=st["mu_root"], mu_cap=st["mu_cap"], chunk_steps=jnp.full(b, trips),
               chunk_rounds=jnp.full(b, rounds))
    if "mu_floor" in st:
        out["mu_floor"] = st["mu_floor"]
    if "no_start" in st:
        out["no_start"] = st["no_start"]
    return out


# paths vmapped together on an accelerator: a chunk steps until its slowest path ends, so larger chunks wait
# longer. Measured on one H100 (benchmarks/results/gpu_*_chunks.json, d556990), B = 10000, jerk 1000: 3,023 paths/s
# in chunks of 1000, 2,737 of 2000, 1,865 of 10000 (jerk 100: 1,498 and 1,640 in chunks of 1000 and 2000)
GPU_CHUNK = 1000
GPU_UNROLL = 1  # on an accelerator: node rows per loop iteration of the banded factorisation's scans
GPU_SHARE = None  # on an accelerator: the share of `_stage` (None: BATCHED)
GPU_SOLVER = "cr"  # on an accelerator: the Newton systems' solver (see `_centre_step`)
CPU_GROUP = 32  # on a CPU: paths per call (solved one after another in it: fewer calls, measured faster)
TASKS_PER_WORKER = 4  # on a CPU: calls per thread at least, so that the threads end about together


def _solve_chunks(arrays, count, newton, outer, tol, chunk=GPU_CHUNK, rows_per_node=ROWS_PER_NODE, unroll=1,
                  share=None, solver="scan"):
    """The first `count` paths of arrays (B, ...), B a multiple of chunk, in chunks of `chunk` paths that run
    one after another; the outputs of the other paths are zeros."""
    b = arrays["delta"].shape[0]
    part = lambda i: {k: jax.lax.dynamic_slice_in_dim(v, i * chunk, chunk) for k, v in arrays.items()}
    solve = lambda i, run=True: _flat(part(i), newton, outer, tol, rows_per_node, run, unroll, share, solver)
    shapes = jax.eval_shape(lambda: solve(0, run=False))
    zeros = jax.tree_util.tree_map(lambda v: jnp.zeros((b,) + v.shape[1:], v.dtype), shapes)
    put = lambda i, out: jax.tree_util.tree_map(
        lambda whole, part: jax.lax.dynamic_update_slice_in_dim(whole, part, i * chunk, 0), out, solve(i))
    return jax.lax.fori_loop(0, (count + chunk - 1) // chunk, put, zeros)


_solve = _cache.Program(_solve_chunks, "ipm", static_argnames=("newton", "outer", "chunk", "rows_per_node", "unroll",
                                                               "share", "solver"),
                        tuned=("jtotp.ipm:_solve", _xla.whole_loops))
