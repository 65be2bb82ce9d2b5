"""Retiming on Ray (`pip install "jtotp[ray]"`): a batch in shards over a pool of Ray actors (`retime_ray`), or a
Ray Dataset of paths streamed through actors (`retime_dataset`).

Each actor runs jtotp in its own process, in-process (HiGHS's threads are the actor's CPUs, no nested worker
processes), and stays warm between calls: robots are kept by `Robot.key`, so a model's MJX programs compile once
per actor (or load from jtotp's disk cache on its machine). A robot travels as its fields and MJB bytes (see
`Robot.__getstate__`), never as JAX objects. Every shard uses the backend that `jtotp.retime` would use for the
whole batch (or the one given), so the result equals `jtotp.retime`'s on one machine.

Faults: Ray restarts a dead actor (max_restarts=-1), but its calls in flight are lost (ActorDiedError, or
ActorUnavailableError after a node is removed, whatever `max_task_retries` says), so the driver keeps each shard
by index and runs it again on the next actor that answers; results are kept by index, so none is lost or doubled.
"""

from __future__ import annotations

import dataclasses
import functools
import os

import jax
import numpy as np

from . import ends as ends_mod
from . import path as path_mod
from . import samples
from .backend import HighsBackend
from .limits import FIELDS, Limits, normalise
from .result import RetimeResult, Status, concatenate
from .retime import _WhenCompiled, _backend, retime

RAY_NEEDED = 'jtotp.distributed needs Ray: pip install "jtotp[ray]"'
ATTEMPTS = 3  # runs of one shard before retime_ray gives up (a shard that ends its worker every time)
SAMPLE_COLUMNS = ("t", "sdot", "q", "qd", "qdd", "jerk")  # retime_dataset's with rate_hz (and tau with a robot)


def _ray():
    try:
        import ray
    except ImportError:
        raise ImportError(RAY_NEEDED) from None
    return ray


@dataclasses.dataclass(frozen=True)
class _Recorded(_WhenCompiled):
    """`backend=None`'s choice on a CPU (the IPM once compiled, else HiGHS), recorded so that every shard takes it."""

    chosen: list = dataclasses.field(default_factory=list)

    def choose(self, problems, deferred=None):
        self.chosen.append(super().choose(problems, deferred))
        return self.chosen[-1]


def _one_valid(waypoints: np.ndarray, limits: Limits):
    """The first path of a batch with finite waypoints, (1, W, dof), and its limits; (None, None) if none is."""
    valid = np.flatnonzero(np.all(np.isfinite(waypoints), axis=(1, 2)))[:1]
    return (waypoints[valid], limits.take(valid)) if len(valid) else (None, None)


def _resolve(backend, n_paths: int, path, limits: Limits, robot, kwargs: dict):
    """The backend object that `retime` takes for a whole batch of `n_paths` paths, here in this worker. Where that
    is "the IPM if compiled" (`_WhenCompiled`), the choice is made on one valid path of the batch (`path`,
    (1, W, dof), from `_one_valid`): on a CPU the IPM is called in groups of a fixed size, so one path's program
    is every path's."""
    strategy = _backend(backend, n_paths, kwargs.get("third_order", "slp"))
    if not isinstance(strategy, _WhenCompiled):
        return strategy
    if path is None:
        return HighsBackend()
    probe = _Recorded(small=strategy.small)  # the whole batch's rule, not the probe's one path
    retime(path, limits, robot=robot, **dict(kwargs, backend=probe))
    return probe.chosen[0] if probe.chosen else HighsBackend()


def _cpus() -> int:
    """The CPUs Ray assigned to this worker: HiGHS's threads."""
    return max(1, int(_ray().get_runtime_context().get_assigned_resources().get("CPU", 1)))


class _Solver:
    """A Ray actor's jtotp (see the module doc); robots are kept by key, so their compiled programs stay warm."""

    def __init__(self):
        self._robots = {}

    def _robot(self, robot):
        return None if robot is None else self._robots.setdefault(robot.key, robot)

    def ping(self) -> int:
        return os.getpid()

    def backend(self, backend, n_paths, path, limits, robot, kwargs):
        return _resolve(backend, n_paths, path, limits, self._robot(robot), dict(kwargs, workers=_cpus()))

    def retime(self, waypoints, limits, robot, kwargs):
        res = retime(waypoints, limits, robot=self._robot(robot), **{"workers": _cpus(), **kwargs})
        return dataclasses.replace(res, robot=None)  # the driver puts its own back: no model on the wire per shard


@functools.lru_cache(maxsize=None)
def _actor_class():
    return _ray().remote(_Solver)


def connect(address=None):
    """Ray, connected to `address` (as `ray.init`; None: RAY_ADDRESS or a new local Ray) unless it is initialised."""
    ray = _ray()
    if not ray.is_initialized():
        ray.init(address=address)
    return ray


_POOLS: dict = {}  # (Ray job, CPUs, GPUs) -> actor handles, held: a Ray actor ends with its last handle


def _pool(ray, actors, cpus, gpus, n_shards: int) -> list:
    """`actors` of this job's actors of `cpus` CPUs and `gpus` GPUs, started where missing and kept for later calls
    (warm); by default as many as the cluster's CPUs (or GPUs) hold, at most one per shard."""
    if actors is None:
        have = ray.cluster_resources()
        actors = min(n_shards, int(have.get("GPU", 0) // gpus) if gpus else int(have.get("CPU", 1) // cpus))
    pool = _POOLS.setdefault((ray.get_runtime_context().get_job_id(), cpus, gpus), [])
    while len(pool) < max(1, actors):
        pool.append(_actor_class().options(num_cpus=cpus, num_gpus=gpus, max_restarts=-1,
                                           max_task_retries=0).remote())
    return pool[:max(1, actors)]


def release() -> int:
    """Ends the actors that `retime_ray` keeps warm (they hold their CPUs and GPUs until the driver ends); returns
    how many there were. The next `retime_ray` starts new ones."""
    ray = _ray()
    actors = [a for pool in _POOLS.values() for a in pool]
    _POOLS.clear()
    if ray.is_initialized():
        for actor in actors:
            ray.kill(actor, no_restart=True)
    return len(actors)


def _run_shards(ray, pool: list, submit, n_shards: int) -> list:
    """Each shard's result by index. An actor takes a shard once it answers a ping (one that restarts elsewhere or
    waits for resources holds up nothing); a shard whose actor died or became unreachable goes back to the queue
    for the next free actor, and its actor is pinged again; a ping that fails drops the actor from the pool."""
    results, attempts = [None] * n_shards, [0] * n_shards
    todo, idle = list(range(n_shards)), []
    pending = {actor.ping.remote(): (actor, None) for actor in pool}
    while any(r is None for r in results):
        todo = [k for k in todo if results[k] is None]
        while todo and idle:
            k, actor = todo.pop(0), idle.pop()
            attempts[k] += 1
            if attempts[k] > ATTEMPTS:
                raise RuntimeError(f"retime_ray: shard {k} ended its Ray worker {ATTEMPTS} times; retime its paths "
                                   "with jtotp.retime to see why")
            pending[submit(actor, k)] = (actor, k)
        if not pending:
            raise RuntimeError(f"retime_ray: every Ray actor of the pool ({len(pool)}) died; "
                               f"{sum(r is None for r in results)} of {n_shards} shards not done")
        (ref,), _ = ray.wait(list(pending), num_returns=1)
        actor, k = pending.pop(ref)
        try:
            value = ray.get(ref)
        except ray.exceptions.RayActorError:
            if k is not None:
                todo.insert(0, k)
                pending[actor.ping.remote()] = (actor, None)
            elif actor in pool:
                pool.remove(actor)
            continue
        if k is not None and results[k] is None:
            results[k] = value
        idle.append(actor)
    return results


def _first_answer(ray, pool: list, call):
    """`call(actor)`'s value from the first actor of the pool that runs it."""
    for actor in pool:
        try:
            return ray.get(call(actor))
        except ray.exceptions.RayActorError:
            continue
    raise RuntimeError(f"retime_ray: every Ray actor of the pool ({len(pool)}) died")


def _limits_of(limits: Limits, robot) -> Limits:
    return limits.replace(torque=robot.limits.torque) if robot is not None and limits.torque is None else limits


def _check_ends(w: np.ndarray, retime_kwargs: dict) -> ends_mod.Ends:
    """The batch's end states (popped from `retime_kwargs`), checked as `retime` checks them for the whole batch:
    shapes and values, and each velocity against its path's tangent at s = 0 and s = 1 (the spline that `retime`
    samples, evaluated at the ends only), and each acceleration against the path there, so that an error names the
    path's index in the batch and comes before anything is sent."""
    ends = ends_mod.check(w.shape, **ends_mod.pop_given(retime_kwargs))
    if (ends.given or ends.accelerating) and retime_kwargs.get("bc_type", "not-a-knot") in path_mod.BC_TYPES:
        grid = np.array([0.0, 0.5, 1.0])  # the ends' q', q'' do not depend on the grid (else: retime's error)
        with jax.enable_x64(True):
            batch, _ = samples.sample(w, retime_kwargs.get("knots"), None, grid,
                                      retime_kwargs.get("bc_type", "not-a-knot"), None, True)
        x = ends.x(batch.dq[:, [0, -1]], batch.valid)
        if ends.accelerating:
            ends.u(batch.dq[:, [0, -1]], batch.ddq[:, [0, -1]], x, batch.valid)
    return ends


def retime_ray(waypoints, limits: Limits, *, robot=None, shard: int = 256, address=None, actors: int | None = None,
               cpus_per_actor: int = 1, gpus_per_actor: float = 0, **retime_kwargs) -> RetimeResult:
    """`jtotp.retime(waypoints, limits, robot=robot, **retime_kwargs)` of a batch (B, W, dof) on Ray: in shards of
    `shard` paths over `actors` Ray actors (default: as many as the cluster's CPUs, or GPUs, allow) of
    `cpus_per_actor` CPUs (HiGHS's threads) and `gpus_per_actor` GPUs each, gathered in input order. Connects to
    `address` (as `ray.init`; None: RAY_ADDRESS or a local Ray) unless Ray is initialised. Per-path limits
    ((B, dof) arrays) are split with the paths, and so are per-path end states (`start_velocity`, `end_velocity`
    (B, dof), `start_speed`, `end_speed` (B,), `start_acceleration`, `end_acceleration` (B, dof)): they are checked here for the whole batch, against each path's
    tangent too, with `retime`'s errors, before any shard is sent. The result equals `jtotp.retime`'s with the same
    backend."""
    w = np.asarray(waypoints, np.float64)
    if w.ndim != 3 or len(w) == 0:
        raise ValueError(f"waypoints: retime_ray takes a batch (B, W, dof) with B >= 1, got shape {w.shape}; "
                         "retime one path with jtotp.retime")
    if isinstance(shard, bool) or int(shard) != shard or shard < 1:
        raise ValueError(f"shard: expected a positive number of paths per shard, got {shard!r}")
    if robot is not None and w.shape[2] != robot.dof:
        raise ValueError(f"waypoints have {w.shape[2]} columns but the robot retimes {robot.dof} joints "
                         f"{list(robot.joint_names)}; pass one column per retimed joint")
    limits = _limits_of(limits, robot)
    normalise(limits, w.shape[2], n_paths=len(w))  # bad limits are refused here, not in every shard
    retime_kwargs.pop("progress", None)  # a bar per worker would only clutter the driver's log
    given = retime_kwargs.pop("backend", None)
    ends = _check_ends(w, retime_kwargs)  # bad end states too, with the whole batch's path indices
    ray = connect(address)
    bounds = [(a, min(a + int(shard), len(w))) for a in range(0, len(w), int(shard))]
    pool = _pool(ray, actors, cpus_per_actor, gpus_per_actor, len(bounds))
    robot_ref = ray.put(robot)
    backend = _first_answer(ray, pool, lambda a: a.backend.remote(given, len(w), *_one_valid(w, limits), robot_ref,
                                                                  retime_kwargs))
    kwargs = dict(retime_kwargs, backend=backend)

    def submit(actor, k):
        a, b = bounds[k]
        return actor.retime.remote(w[a:b], limits.take(slice(a, b)), robot_ref,
                                   dict(kwargs, **ends.take(slice(a, b))))

    used = list(pool)
    res = concatenate(_run_shards(ray, pool, submit, len(bounds)))
    for held in _POOLS.values():  # actors whose ping failed are gone for good
        held[:] = [a for a in held if a in pool or a not in used]
    return dataclasses.replace(res, robot=robot)


def _waypoints(row) -> np.ndarray:
    """One row's (W, dof) waypoints: a tensor, or nested lists as Parquet lists come (arrays of arrays)."""
    return np.array([np.asarray(p, np.float64) for p in row], np.float64)


def _limit_columns(batch: dict, limits: Limits, n: int) -> Limits:
    """The batch's limits: columns named after a kind ((dof,) or a number per row: |value| <= limit) or pairs
    `lower_<kind>`, `upper_<kind>` replace that kind of `limits` with per-path rows."""
    rows = lambda col: np.array([np.asarray(v, np.float64) for v in batch[col]]).reshape(n, -1)
    given = {}
    for kind in FIELDS:
        if kind in batch:
            given[kind] = rows(kind)
        elif f"lower_{kind}" in batch and f"upper_{kind}" in batch:
            given[kind] = (rows(f"lower_{kind}"), rows(f"upper_{kind}"))
    return limits.replace(**given)


def _rows(res, rate_hz) -> dict:
    """The result columns of a batched result, one entry per path (samples: empty for a path that is not OK)."""
    out = dict(duration=np.asarray(res.duration), status=np.asarray(res.status, np.int64),
               status_name=np.array([Status(int(v)).name for v in res.status]), message=np.array(res.message),
               s=np.broadcast_to(res.s, res.x.shape).copy(), x=res.x)
    if rate_hz is not None:
        samples = [res[i].sample(rate_hz) if res.ok[i] else None for i in range(len(res))]
        empty = lambda col: np.zeros((0,) if col in ("t", "sdot") else (0, res.q.shape[-1]))
        for col in SAMPLE_COLUMNS + (("tau",) if res.robot is not None else ()):
            out[col] = [empty(col) if tr is None else getattr(tr, col) for tr in samples]
    return out


class _DatasetSolver:
    """`retime_dataset`'s callable class: one per Ray Data actor, warm across its batches."""

    def __init__(self, limits, robot, kwargs, n_paths, rate_hz, ends=None):
        self.limits, self.robot, self.n_paths, self.rate_hz = limits, robot, n_paths, rate_hz
        self.kwargs = dict(kwargs)
        self.backend = self.kwargs.pop("backend", None)
        self.ends = dict(ends or {})  # the keywords' end states, one for every row
        self.resolved = False

    def _ends(self, batch: dict, n: int, idx) -> dict:
        """The end states of the rows `idx`: a column of that name (one value per row) or the keyword's."""
        out = dict(self.ends)
        for name in ends_mod.NAMES + ends_mod.ACCEL_NAMES:
            if name in batch:
                out[name] = np.array([np.asarray(v, np.float64) for v in batch[name]]).reshape(n, -1)[idx]
                out[name] = out[name][:, 0] if name.endswith("speed") else out[name]
        return out

    def __call__(self, batch: dict) -> dict:
        rows = [_waypoints(r) for r in batch["waypoints"]]
        n = len(rows)
        limits = _limit_columns(batch, self.limits, n)
        kwargs = {"workers": _cpus(), **self.kwargs}
        groups = {}
        for i, r in enumerate(rows):  # ragged W: one retime per shape
            groups.setdefault(r.shape, []).append(i)
        if not self.resolved:  # once per worker, on its first batch (see retime_dataset)
            idx = np.array(next(iter(groups.values())))
            self.backend = _resolve(self.backend, self.n_paths, *_one_valid(np.stack([rows[i] for i in idx]),
                                                                            limits.take(idx)), self.robot, kwargs)
            self.resolved = True
        cols = {}
        for idx in groups.values():
            ends = self._ends(batch, n, np.array(idx))
            res = retime(np.stack([rows[i] for i in idx]), limits.take(np.array(idx)), robot=self.robot,
                         **dict(kwargs, backend=self.backend), **ends)
            for k, v in _rows(res, self.rate_hz).items():
                col = cols.setdefault(k, [None] * n)
                for j, i in enumerate(idx):
                    col[i] = v[j]
        out = {k: v for k, v in batch.items() if k != "waypoints"}
        clash = sorted(set(out) & set(cols))
        if clash:
            raise ValueError(f"retime_dataset: the input has columns {clash}, which the results use; rename them")
        for k, v in cols.items():
            out[k] = _column(v)
        return out


def _column(values: list):
    """A numpy column of per-row values: a plain array where they stack, else an object array of arrays."""
    shapes = {np.shape(v) for v in values}
    if len(shapes) == 1:
        return np.array(values)
    col = np.empty(len(values), object)
    col[:] = values
    return col


def retime_dataset(ds, limits: Limits, *, robot=None, rate_hz: float | None = None, batch_size: int = 256,
                   actors: int | None = None, cpus_per_actor: int = 1, gpus_per_actor: float = 0,
                   **retime_kwargs):
    """A Ray Dataset of results from a Ray Dataset of paths (a `waypoints` column of (W, dof) arrays; W may differ
    between rows), streamed through Ray Data actors (`actors`: a number, a (min, max) autoscaling pool, or None:
    Ray Data's default) of `cpus_per_actor` CPUs and `gpus_per_actor` GPUs, in batches of `batch_size` rows.
    Out: every input column but `waypoints`, unchanged (results join back by any id), and
    duration, status, status_name, message, s, x per path; with `rate_hz` also the samples t, sdot, q, qd, qdd,
    jerk (and tau with a robot) of `RetimeResult.sample` (empty for a path that is not OK). Per-path limits may
    come as columns (`_limit_columns`). With `backend=None` the backend is `retime`'s for a batch of the dataset's
    size (`ds.count()`, from metadata for Parquet); where that is "the IPM once compiled" each worker decides once,
    on its first batch (its machine's disk cache), so pass `backend=` for one solver throughout a cluster.
    Moving end states, as in `retime`: a keyword `start_velocity`, `end_velocity`, `start_acceleration`,
    `end_acceleration` ((dof,)), `start_speed`, `end_speed` (a number) holds for every row; per-row values come as columns of those names (a (dof,) array
    or a number per row, 0 for rest; a column replaces the keyword), passed through to the output like the
    others. Rows have no fixed position in a streamed dataset, so per-path arrays are not taken as keywords. The
    keywords are checked here; a column's values, and every velocity against its path's tangent, by `retime` in
    the worker (a bad one raises its ValueError there, which stops the dataset's execution; "path i" counts the
    rows of one waypoint count within that batch). Rows with moving ends take the backend as `retime` does.
    The actors that `retime_ray` keeps warm are released first (see `release`)."""
    _ray()
    if rate_hz is not None and not rate_hz > 0:
        raise ValueError(f"rate_hz must be positive, got {rate_hz!r}")
    if not isinstance(limits, Limits):
        raise ValueError(f"limits: expected a jtotp.Limits, got {type(limits).__name__}")
    ends = ends_mod.pop_given(retime_kwargs)
    for k, v in ends.items():
        one = ("joint speed (a number)" if k.endswith("speed") else
               f"joint {'acceleration' if k.endswith('acceleration') else 'velocity'} (dof,)")
        if np.ndim(v) != (0 if k.endswith("speed") else 1):
            raise ValueError(f"{k}: retime_dataset takes one {one} for every row, got shape {np.shape(v)}; per-row "
                             f"values come as a column {k!r}")
    dof = {len(v) for k, v in ends.items() if not k.endswith("speed")}
    ends_mod.check((1, 2, max(dof, default=1)), **ends)
    release()  # retime_ray's warm actors would hold the CPUs (GPUs) that Ray Data's actors wait for
    n_paths = ds.count() if retime_kwargs.get("backend") is None else 0
    retime_kwargs.pop("progress", None)
    return ds.map_batches(_DatasetSolver, batch_size=batch_size, batch_format="numpy", concurrency=actors,
                          num_cpus=cpus_per_actor, num_gpus=gpus_per_actor,
                          fn_constructor_kwargs=dict(limits=limits, robot=robot, kwargs=retime_kwargs,
                                                     n_paths=n_paths, rate_hz=rate_hz, ends=ends))
