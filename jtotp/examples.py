"""Bundled example data: candidate paths for a 7-DOF arm (the bundled robot carries its own data sheet)."""

from __future__ import annotations

import importlib.resources

import numpy as np


def example_paths() -> np.ndarray:
    """16 pick-and-place-like candidate paths, (16, 6, 7) waypoints in rad (examples/make_example_paths.py)."""
    with importlib.resources.files("jtotp").joinpath("data/example_paths.npz").open("rb") as f:
        return np.load(f)["waypoints"]
