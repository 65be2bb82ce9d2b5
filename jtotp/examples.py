"""Bundled example data: candidate paths for a 7-DOF arm and the Franka Panda's data-sheet kinematic limits."""

from __future__ import annotations

import importlib.resources

import numpy as np

from .limits import Limits

# Franka Emika Panda, maker's data sheet (rad/s, rad/s^2, rad/s^3), joints 1-7.
PANDA_VELOCITY = np.array([2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61])
PANDA_ACCELERATION = np.array([15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0])
PANDA_JERK = np.array([7500.0, 3750.0, 5000.0, 6250.0, 7500.0, 10000.0, 10000.0])


def example_paths() -> np.ndarray:
    """16 pick-and-place-like candidate paths, (16, 6, 7) waypoints in rad (examples/make_example_paths.py)."""
    with importlib.resources.files("jtotp").joinpath("data/example_paths.npz").open("rb") as f:
        return np.load(f)["waypoints"]


def panda_limits(jerk=True) -> Limits:
    """The Panda's velocity, acceleration and (optionally) jerk limits."""
    return Limits(velocity=PANDA_VELOCITY, acceleration=PANDA_ACCELERATION, jerk=PANDA_JERK if jerk else None)
