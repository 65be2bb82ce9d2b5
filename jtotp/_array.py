"""Array-module dispatch: the same formulas run on numpy (host-side loop) and on jax (traced, batched)."""

import jax
import jax.numpy as jnp
import numpy as np


def xp_of(*arrays):
    return jnp if any(isinstance(a, jax.Array) for a in arrays) else np


def safe(xp, v):
    """v where v > 0, else 1 (keeps both branches of a `where` finite, so gradients stay finite too)."""
    return xp.where(v > 0, v, 1.0)


def put(a, index, value):
    """a with a[index] = value: in place for a numpy array (callers pass one of their own), `.at[].set` for jax."""
    if isinstance(a, np.ndarray):
        a[index] = value
        return a
    return a.at[index].set(value)
