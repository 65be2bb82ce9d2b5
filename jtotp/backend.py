"""LP backends: a small strategy interface and the HiGHS implementation (dual simplex, warm-started in place).

The SLP loop talks to an `LPModel` through six calls: solve, the primal solution and objective, the row
duals, and in-place changes of costs, coefficients and row bounds, plus appending rows. A model is kept alive
across SLP iterations so that HiGHS restarts from the previous basis.
"""

from __future__ import annotations

import ctypes
import dataclasses
import os
import sys
import threading

import numpy as np

_first_lock = threading.Lock()
_first_done = False


def _new_highs(highspy):
    """highspy.Highs(); the process's first one prints a banner on the C stdout, which is kept off stdout."""
    global _first_done
    with _first_lock:
        if _first_done:
            return highspy.Highs()
        sys.stdout.flush()
        saved, devnull = os.dup(1), os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, 1)
        try:
            h = highspy.Highs()
            ctypes.CDLL(None).fflush(None)
        finally:
            os.dup2(saved, 1)
            os.close(saved)
            os.close(devnull)
        _first_done = True
        return h


@dataclasses.dataclass(frozen=True)
class CSR:
    """Rows of a sparse matrix: lower <= A x <= upper (use +-inf for one-sided rows)."""

    lower: np.ndarray
    upper: np.ndarray
    indptr: np.ndarray
    indices: np.ndarray
    values: np.ndarray

    @staticmethod
    def from_dense_band(lower, upper, cols, values) -> "CSR":
        """Rows whose entries are `values[r, i]` at columns `cols[r, i]`; entries with cols < 0 are dropped."""
        cols, values = np.asarray(cols), np.asarray(values, dtype=np.float64)
        keep = cols >= 0
        counts = keep.sum(axis=1)
        indptr = np.concatenate([[0], np.cumsum(counts)]).astype(np.int32)
        return CSR(np.asarray(lower, np.float64), np.asarray(upper, np.float64), indptr,
                   cols[keep].astype(np.int32), values[keep])

    @property
    def n_rows(self) -> int:
        return len(self.lower)

    @staticmethod
    def empty() -> "CSR":
        z = np.zeros(0)
        return CSR(z, z, np.zeros(1, np.int32), np.zeros(0, np.int32), z)

    @staticmethod
    def concat(parts) -> "CSR":
        offsets = np.cumsum([0] + [len(p.values) for p in parts[:-1]])
        indptr = np.concatenate([[0]] + [p.indptr[1:] + o for p, o in zip(parts, offsets)]).astype(np.int32)
        cat = lambda name: np.concatenate([getattr(p, name) for p in parts])
        return CSR(cat("lower"), cat("upper"), indptr, cat("indices").astype(np.int32), cat("values"))


class LPStatus:
    OPTIMAL, INFEASIBLE, ERROR = "optimal", "infeasible", "error"


class HighsModel:
    """One HiGHS LP, minimised, modified in place between solves."""

    def __init__(self, cost, col_lower, col_upper, rows: CSR, options: dict):
        import highspy  # the backend is the only place that needs it

        self._h = h = _new_highs(highspy)
        self._hs = highspy
        h.setOptionValue("output_flag", False)
        for key, value in options.items():
            h.setOptionValue(key, value)
        value = lambda key: (lambda v: v[1] if isinstance(v, tuple) else v)(h.getOptionValue(key))  # (status, value)
        self._defaults = {key: value(key) for opts in self.RETRIES for key, _ in opts}
        h.addVars(len(cost), np.asarray(col_lower, np.float64), np.asarray(col_upper, np.float64))
        h.changeColsCost(len(cost), np.arange(len(cost), dtype=np.int32), np.asarray(cost, np.float64))
        self.n_rows = 0
        self.add_rows(rows)

    def add_rows(self, rows: CSR) -> np.ndarray:
        """Appends rows; returns their indices."""
        start = self.n_rows
        if rows.n_rows:
            self._h.addRows(rows.n_rows, rows.lower, rows.upper, len(rows.values), rows.indptr, rows.indices,
                            rows.values)
            self.n_rows += rows.n_rows
        return np.arange(start, self.n_rows, dtype=np.int32)

    def add_cols(self, cost, lower, upper) -> np.ndarray:
        """Appends columns (with no entries yet); returns their indices."""
        start = self._h.getNumCol()
        self._h.addVars(len(cost), np.asarray(lower, np.float64), np.asarray(upper, np.float64))
        idx = np.arange(start, start + len(cost), dtype=np.int32)
        self._h.changeColsCost(len(cost), idx, np.asarray(cost, np.float64))
        return idx

    def change_costs(self, cols, cost) -> None:
        cols = np.asarray(cols, np.int32)
        self._h.changeColsCost(len(cols), cols, np.asarray(cost, np.float64))

    def change_coefficients(self, rows, cols, values) -> None:
        change = self._h.changeCoeff
        for r, c, v in zip(np.asarray(rows).tolist(), np.asarray(cols).tolist(), np.asarray(values).tolist()):
            change(r, c, v)

    def change_col_bounds(self, cols, lower, upper) -> None:
        cols = np.asarray(cols, dtype=np.int32)
        self._h.changeColsBounds(len(cols), cols, np.asarray(lower, np.float64), np.asarray(upper, np.float64))

    def change_row_bounds(self, rows, lower, upper) -> None:
        rows = np.asarray(rows, np.int32)
        self._h.changeRowsBounds(len(rows), rows, np.asarray(lower, np.float64), np.asarray(upper, np.float64))

    # on numerical trouble (status unknown): a cold start, then another scaling, then the interior point method
    RETRIES = ((), (("simplex_scale_strategy", 4),), (("solver", "ipm"),))

    def solve(self) -> str:
        """Runs the solver (releases the GIL); returns an `LPStatus`. A warm simplex that ends in numerical
        trouble is retried cold with the options of `RETRIES` in turn (then the defaults are restored)."""
        h, hs = self._h, self._hs
        done = (hs.HighsModelStatus.kOptimal, hs.HighsModelStatus.kInfeasible)
        h.run()
        status = h.getModelStatus()
        for options in self.RETRIES:
            if status in done:
                break
            h.clearSolver()
            for key, value in options:
                h.setOptionValue(key, value)
            h.run()
            status = h.getModelStatus()
            for key, value in options:
                h.setOptionValue(key, self._defaults[key])
        if status == hs.HighsModelStatus.kOptimal:
            return LPStatus.OPTIMAL
        if status == hs.HighsModelStatus.kInfeasible:
            return LPStatus.INFEASIBLE
        return LPStatus.ERROR

    def primal(self) -> np.ndarray:
        return np.asarray(self._h.getSolution().col_value)

    def row_duals(self) -> np.ndarray:
        return np.asarray(self._h.getSolution().row_dual)

    def col_duals(self) -> np.ndarray:
        return np.asarray(self._h.getSolution().col_dual)

    def objective(self) -> float:
        return float(self._h.getInfo().objective_function_value)


@dataclasses.dataclass(frozen=True)
class HighsBackend:
    """Per-path HiGHS LPs (the reference backend). `options` are HiGHS options: presolve off is faster here, and
    so is Devex pricing: the SLP's warm LPs take 5-30 simplex iterations on thousands of rows, and the dual
    steepest-edge weights that HiGHS chooses by default are recomputed over every row at each solve (bundled
    paths, N = 1000: 183 ms a path against 601; N = 100: 10-20% faster; the same solutions; measured ad hoc
    in session 25, not by a script in benchmarks/)."""

    options: tuple = (("presolve", "off"), ("solver", "simplex"), ("primal_feasibility_tolerance", 1e-10),
                      ("dual_feasibility_tolerance", 1e-10), ("simplex_dual_edge_weight_strategy", 1))

    def model(self, cost, col_lower, col_upper, rows: CSR) -> HighsModel:
        return HighsModel(cost, col_lower, col_upper, rows, dict(self.options))
