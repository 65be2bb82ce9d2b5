"""The dense-check repair: paths whose control-rate samples exceed a limit are solved again with that limit's
bounds shrunk at the nodes next to each excess (`retime(..., dense_check=rate_hz)`). The samples' dynamics come
from each path's coefficients interpolated in s (`path_terms`), evaluated once for all rounds."""

from __future__ import annotations

import dataclasses

import numpy as np

from . import path_terms, trajectory
from .result import Status


def repair(res, outs, solve_all, finish, single, rate_hz, tol, rounds):
    """Re-solves the paths whose dense samples exceed a limit by more than `tol`, with that limit's bounds shrunk
    at the nodes next to each excess by the measured ratio (cumulatively), until every dense ratio <= 1 + tol."""
    n = len(outs)
    item = (lambda r, i: r) if single else (lambda r, i: r[i])
    derate, hits = [{} for _ in range(n)], [{} for _ in range(n)]
    ratio, used = np.full(n, np.nan), np.zeros(n, dtype=np.int64)
    grid_duration = np.array(res.duration, dtype=np.float64, ndmin=1)
    pending = [i for i, o in enumerate(outs) if o[1] == Status.OK and o[0] is not None]
    terms = {}  # the robot's coefficients along each path, interpolated in s: evaluated once for every round
    if pending and res.robot is not None:
        tool = trajectory.tool_limited(res.limits)
        terms = dict(zip(pending, path_terms.path_terms([item(res, i) for i in pending], tool)))
    for round_ in range(rounds + 1):
        redo = []
        for i in pending:
            nodes = trajectory.node_ratios(item(res, i), rate_hz, terms.get(i))
            ratio[i] = max((float(v.max()) for v in nodes.values()), default=0.0)
            if ratio[i] <= 1 + tol:
                continue
            if round_ == rounds:
                outs[i] = (outs[i][0], Status.MAX_ITER, f"dense check: worst ratio {ratio[i]:.4f} after {rounds} "
                                                       "rounds of shrinking the limits; last profile kept")
                continue
            for kind, v in nodes.items():
                f, n_hit = derate[i].get(kind, np.ones_like(v)), hits[i].get(kind, np.zeros_like(v))
                over = v > 1 + tol
                # shrink by the excess; where a bound was shrunk before and still fails, by a growing power of it
                # (the excess there is partly caused by neighbouring rows, so the plain ratio converges slowly)
                derate[i][kind] = np.where(over, f / (np.where(over, v, 1.0) * (1 + tol)) ** (1 + n_hit), f)
                hits[i][kind] = n_hit + over
            redo.append(i)
        if not redo:
            break
        for i, out in zip(redo, solve_all([(i, derate[i]) for i in redo], f"dense check, round {round_ + 1}")):
            used[i] += 1
            if out[1] != Status.OK:
                out = (out[0], out[1], f"{out[2]} (after shrinking the limits for the dense check, round {used[i]})")
            outs[i] = out
        pending = [i for i in redo if outs[i][1] == Status.OK]
        res = finish(outs)
    for i, (solved, status, msg) in enumerate(outs):
        if status == Status.OK and np.isfinite(ratio[i]):
            cost = 100 * (float(np.atleast_1d(res.duration)[i]) / grid_duration[i] - 1) if grid_duration[i] > 0 else 0.0
            outs[i] = (solved, status, f"{msg}; dense check at {rate_hz:g} Hz: worst ratio {ratio[i]:.4f} after "
                                       f"{used[i]} re-solves, motion time +{cost:.2f}%")
    res = finish(outs)
    extra = dict(grid_duration=grid_duration, dense_ratio=ratio, dense_rounds=used)
    if single:
        extra = {k: v[0] for k, v in extra.items()}
    return outs, dataclasses.replace(res, **extra)
