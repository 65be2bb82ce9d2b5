"""jtotp: JAX-differentiable batch retimer for robot paths with velocity, acceleration, jerk and torque limits.

Importing jtotp changes nothing in the process: no jax.config value, no XLA_FLAGS. Its entry points compute in
float64 inside `jax.enable_x64(True)`; its programs carry their own compiler options (`jtotp._xla`) and are kept
compiled on disk (`jtotp._cache`).
"""

from ._cache import wait_compiled
from .backend import HighsBackend
from .dynamics import Robot, RobotModelError
from .ipm import IpmBackend
from .limits import Limits
from .path import SampledPath, chord_knots, sample_spline
from .result import RetimeResult, Status
from .retime import retime
from .sensitivity import motion_time

__all__ = ["HighsBackend", "IpmBackend", "Limits", "RetimeResult", "Robot", "RobotModelError", "SampledPath", "Status", "chord_knots", "motion_time", "retime",
           "sample_spline", "wait_compiled"]
__version__ = "0.1.0"
