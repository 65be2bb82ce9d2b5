"""A robot's dynamics coefficients along a path's spline as functions of s, for sampling one path many times.

Along a fixed geometric path the coefficients of the torque (m, c, g: tau = m sddot + c sdot^2 + g) and the tool
site's (v, a) depend on s alone, whatever the time law (the premise of every TOPP method). The dense-check
repair samples each path at 1 kHz once per round, and evaluating MJX at every sample was nearly all of its cost
on the IPM; `path_terms` evaluates them once per path instead, for many paths in one call of the dynamics, at
`DENSITY` points per unit of s, and interpolates them by cubic splines within each piece of the path's spline
(the pieces apart: the coefficients' derivatives jump at its knots, where q''' does). Within a piece they are
smooth, and the interpolation error is O(h^4) (`tests/test_trajectory.py` bounds what it does to the dense
ratios). `Trajectory` samples for export (`sample` without terms) still evaluate the dynamics at each sample.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import scipy.interpolate

from . import path as path_mod

DENSITY = 512  # interpolation points per unit of s (at least MIN_STEPS per piece)
MIN_STEPS = 4


@dataclasses.dataclass(frozen=True)
class PathTerms:
    """Cubic interpolants of one path's coefficients, per piece of its spline (`knots` (W,)): `__call__(s)` gives
    (m, c, g) (M, dof) each at s (M,) and the tool site's (v, a) (M, 3) each (where `tool`, else None)."""

    knots: np.ndarray
    pieces: tuple  # a CubicSpline per piece, of the columns [m, c, g] (+ [v, a] with the tool)
    dof: int
    tool: bool

    def _columns(self, s):
        s = np.asarray(s, np.float64)
        j = np.clip(np.searchsorted(self.knots, s, side="right") - 1, 0, len(self.pieces) - 1)
        out = np.empty((len(s), self.pieces[0].c.shape[-1]))
        for piece in np.unique(j):
            at = j == piece
            out[at] = self.pieces[piece](s[at])
        return out

    def __call__(self, s):
        """((m, c, g), (v, a) or None) at s: every interpolant evaluated once."""
        cols, d = self._columns(s), self.dof
        tool = (cols[:, 3 * d:3 * d + 3], cols[:, 3 * d + 3:]) if self.tool else None
        return (cols[:, :d], cols[:, d:2 * d], cols[:, 2 * d:3 * d]), tool


def _points(knots):
    """The interpolation points of each piece of the spline, its ends included: one array per piece (its two
    ends alone, a line, where the piece is too short in floating point for distinct points)."""
    steps = np.maximum(MIN_STEPS, np.ceil(np.diff(knots) * DENSITY).astype(int))
    points = [np.linspace(a, b, n + 1) for a, b, n in zip(knots[:-1], knots[1:], steps)]
    return [p if np.all(np.diff(p) > 0) else p[[0, -1]] for p in points]


def path_terms(results, tool: bool) -> list:
    """`PathTerms` of single-path results with one robot (each with its spline: `knots`, `coeffs`), from one
    call of the robot's dynamics (and of its tool site's, with `tool`) for all of them."""
    robot = results[0].robot
    points = [_points(np.asarray(r.knots, np.float64)) for r in results]
    flat = [np.concatenate(p) for p in points]
    samples = [path_mod.evaluate_spline(np.asarray(r.knots, np.float64), np.asarray(r.coeffs, np.float64), s)
               for r, s in zip(results, flat)]
    q, d1, d2 = (np.concatenate([getattr(p, k) for p in samples]) for k in ("q", "dq", "ddq"))
    columns = list(robot.coefficients(q, d1, d2))
    if tool:
        columns += list(robot.tool_coefficients(q, d1, d2))
    values = np.concatenate(columns, axis=-1)
    out, start = [], 0
    for r, pts in zip(results, points):
        pieces = []
        for s in pts:
            pieces.append(scipy.interpolate.CubicSpline(s, values[start:start + len(s)], axis=0))
            start += len(s)
        out.append(PathTerms(np.asarray(r.knots, np.float64), tuple(pieces), robot.dof, tool))
    return out
