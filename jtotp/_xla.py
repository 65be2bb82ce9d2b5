"""Compiler options for jtotp's own programs. Nothing here is process-wide: XLA_FLAGS and jax.config are the user's.

On jax < 0.11, XLA's CPU fusion emitters compile the MJX dynamics about 150x slower (and run them slowly), so the
programs that hold MJX are compiled with `xla_cpu_use_fusion_emitters=False`, per jit. On jax >= 0.11 the option
does not exist and nothing is passed.
"""

import importlib.metadata


def _jax_version() -> tuple:
    try:
        return tuple(int(p) for p in importlib.metadata.version("jax").split(".")[:2])
    except (importlib.metadata.PackageNotFoundError, ValueError):
        return (0, 0)


MJX = {"xla_cpu_use_fusion_emitters": False} if _jax_version() < (0, 11) else None

# The gradient's reverse pass through MJX (`Robot.pull_back_program`) at LLVM's optimisation level 0: a path
# optimiser meets its compilation at its first step. Measured on the states of one bundled path (2 cores,
# benchmarks/README.md): 13.6 against 23.7 s to compile; a call of 32 states 7.8 against 2.6 ms
GRADIENT = {**(MJX or {}), "xla_backend_optimization_level": 0}


def whole_loops() -> str:
    """XLA flags for a process of jtotp's own that compiles the interior-point solver (never the user's): XLA's CPU
    runtime runs a program as small kernels at about a microsecond of overhead each, except a while loop whose body
    moves fewer than `xla_cpu_small_while_loop_byte_threshold` bytes per iteration (XLA's default 1024), which it
    compiles into one function. The solver's loops move a few kilobytes per iteration; this threshold compiles
    them whole (measured in session 10: 1.51-1.62 against 1.95-2.87 ms per path; about 70 s to compile against
    15). Empty where the user's XLA_FLAGS already set the extra options (theirs are kept)."""
    import os

    flags = os.environ.get("XLA_FLAGS", "")
    extra = []
    if _jax_version() < (0, 11) and "--xla_cpu_use_fusion_emitters" not in flags:
        extra.append("--xla_cpu_use_fusion_emitters=false")
    if "--xla_backend_extra_options" not in flags:
        extra.append(f"--xla_backend_extra_options=xla_cpu_small_while_loop_byte_threshold={2**40}")
    return " ".join(extra)
