"""The one process-wide setting jtotp makes, at import, before JAX starts its CPU backend.

On jax < 0.11, XLA's CPU fusion emitters compile the MJX dynamics about 150x slower (and run them slowly), so
`--xla_cpu_use_fusion_emitters=false` is appended to XLA_FLAGS unless the user set that flag already. On
jax >= 0.11 the flag does not exist (it aborts the process) and nothing is changed. It only takes effect if
jtotp is imported before the first JAX computation of the process.
"""

import importlib.metadata
import os

FLAG = "--xla_cpu_use_fusion_emitters"


def _jax_version() -> tuple:
    try:
        return tuple(int(p) for p in importlib.metadata.version("jax").split(".")[:2])
    except (importlib.metadata.PackageNotFoundError, ValueError):
        return (0, 0)


def configure() -> None:
    flags = os.environ.get("XLA_FLAGS", "")
    if _jax_version() < (0, 11) and FLAG not in flags:
        os.environ["XLA_FLAGS"] = f"{flags} {FLAG}=false".strip()
