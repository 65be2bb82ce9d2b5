"""jtotp: JAX-differentiable batch retimer for robot paths with velocity, acceleration and jerk limits.

Importing jtotp changes no global JAX setting: its entry points compute in float64 inside
`jax.enable_x64(True)`.
"""

from .backend import HighsBackend
from .limits import Limits
from .path import SampledPath, chord_knots, sample_spline
from .result import RetimeResult, Status
from .retime import retime

__all__ = ["HighsBackend", "Limits", "RetimeResult", "SampledPath", "Status", "chord_knots", "retime",
           "sample_spline"]
__version__ = "0.1.0"
