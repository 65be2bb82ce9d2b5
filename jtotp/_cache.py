"""jtotp's compiled programs, kept on disk so that a machine compiles each of them once, not every process.

A `Program` is a jitted function whose executables are compiled on first use per input shapes and static
arguments (`jax.jit(...).lower(...).compile()`), kept in memory and written, serialized
(`jax.experimental.serialize_executable`), under the cache directory, from which a later process loads them in
milliseconds. The key holds everything an executable depends on: jtotp's source, the jax and jaxlib versions, the
backend, device kind and CPU instruction set, the program's name, its static arguments and the shapes and dtypes
of its inputs. Nothing process-wide is changed (no `jax.config`, no `XLA_FLAGS`).

A program may also have a tuned form (the IPM's: XLA's CPU while loops compiled whole, faster to run and slower to
compile, set by XLA flags that jtotp never puts in the user's process): a process compiles the plain form itself,
starts a detached low-priority process of jtotp's own that compiles the tuned form into the disk cache with those
flags, and switches to it once it is there; later processes load it.

With several local devices (GPUs; on a CPU, devices made with `--xla_force_host_platform_device_count`), a
program's inputs are laid out over all of them along the batch axis (`batch_layout`): XLA then partitions the
vmapped stages (MJX) by paths, each device computing its own. The layout is part of the key.

`in_chunks` runs a vmapped program in calls of one fixed batch size: XLA rounds some programs differently for
different batch sizes (a JAX spline's chord lengths, when the solver's spline was one: by 1e-16, which the SLP
amplified to 5e-11 s in a motion time),
so a path's numbers must come from one executable whatever batch it came in (`jtotp.distributed`'s shards equal a
local call); it also compiles one shape instead of one per batch size.

Directory: $JTOTP_CACHE_DIR, else $XDG_CACHE_HOME/jtotp, else ~/.cache/jtotp. JTOTP_CACHE_DIR=off turns the
disk cache off (each process then compiles once, the plain form only). Called with tracers (inside a user's jit or vmap), a program
is traced like any nested jitted function (with the caller's compiler options) and nothing is cached.
"""

from __future__ import annotations

import concurrent.futures
import functools
import hashlib
import importlib.metadata
import os
import pathlib
import pickle
import platform
import subprocess
import sys
import tempfile
import threading
import time

import jax
import jax.numpy as jnp
import numpy as np

COMPILED = []  # the names of the programs this process compiled (not loaded), in order: for tests and benchmarks
_BACKGROUND = []  # the background compilations this process started (subprocess.Popen)
_THREADS = []  # and those on threads of its own (`in_background`)


def directory() -> pathlib.Path | None:
    """The cache directory, or None when the disk cache is off."""
    value = os.environ.get("JTOTP_CACHE_DIR")
    if value is not None:
        return None if value.strip().lower() in ("", "off", "0", "none") else pathlib.Path(value)
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return pathlib.Path(base) / "jtotp"


@functools.lru_cache(maxsize=1)
def _fingerprint() -> str:
    """What every executable of this process depends on besides its own key."""
    h = hashlib.sha256()
    root = pathlib.Path(__file__).parent
    for f in sorted(root.rglob("*.py")):
        h.update(f.relative_to(root).as_posix().encode())
        h.update(f.read_bytes())
    versions = []
    for dist in ("jax", "jaxlib", "mujoco", "mujoco-mjx"):
        try:
            versions.append(importlib.metadata.version(dist))
        except importlib.metadata.PackageNotFoundError:
            versions.append("-")
    h.update(repr((versions, jax.default_backend(), jax.devices()[0].device_kind, platform.machine(),
                   _cpu_flags())).encode())
    return h.hexdigest()


def _cpu_flags() -> str:
    """The CPU's instruction-set flags (Linux), else the processor's name: executables use what the CPU has."""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith(("flags", "Features")):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor()


class Program:
    """`jax.jit(fn, static_argnames=..., compiler_options=...)` whose executables are cached in memory and on disk
    (see the module doc). Call it like the jitted function: static arguments by keyword. `tuned`: the program's
    tuned form, as (its module attribute "jtotp.ipm:_solve", a function giving the XLA flags it is compiled with)."""

    def __init__(self, fn, name: str, static_argnames=(), compiler_options=None, tuned=None):
        self.name = name
        self.fn = fn
        self.tuned = tuned
        self.static = tuple(static_argnames)
        self.jitted = jax.jit(fn, static_argnames=self.static, compiler_options=compiler_options)
        self.nested = jax.jit(fn, static_argnames=self.static)  # inside a user's trace: options are the caller's
        self._executables = {}
        self._keys = {}  # input signature -> key (`key`)
        self._lock = threading.Lock()

    def __call__(self, *args, **kwargs):
        static = {k: kwargs.pop(k) for k in self.static if k in kwargs}
        leaves, tree = jax.tree_util.tree_flatten((args, kwargs))
        if any(isinstance(leaf, jax.core.Tracer) for leaf in leaves):
            return self.nested(*args, **kwargs, **static)
        if jax.config.jax_disable_jit:  # the user's jax.disable_jit(): op by op, as their own jitted code runs
            return self.fn(*args, **kwargs, **static)
        exe, args, kwargs = self._executable(static, tree, leaves)
        return exe(*args, **kwargs)

    def prepare(self, *args, **kwargs) -> None:
        """Compiles (or loads) the executable for arguments like these (their shapes, dtypes and static values
        count) without running it, so that a later call finds it: e.g. on a thread while other work runs (XLA
        compiles without holding the GIL). A call that needs it meanwhile waits for it rather than compiling it
        too."""
        static = {k: kwargs.pop(k) for k in self.static if k in kwargs}
        leaves, tree = jax.tree_util.tree_flatten((args, kwargs))
        self._executable(static, tree, leaves)

    def _executable(self, static, tree, leaves):
        """(executable, args, kwargs as it takes them) for concrete inputs, compiled or loaded on first use."""
        leaves = [_canonical(leaf) for leaf in leaves]
        key = self.key(static, tree, leaves)
        args, kwargs = jax.tree_util.tree_unflatten(tree, _placed(leaves))
        exe, tuned = self._executables.get(key, (None, False))
        if exe is None or (not tuned and self._tuned_on_disk(key)):
            with self._lock:
                exe, tuned = self._executables.get(key, (None, False))
                if exe is None or (not tuned and self._tuned_on_disk(key)):
                    self._executables[key] = self._load_or_compile(key, args, kwargs, static)
                    exe = self._executables[key][0]
        return exe, args, kwargs

    def _tunable(self) -> bool:
        """Whether the tuned form applies: its flags are the CPU runtime's (and a GPU is not shared with a
        background compilation)."""
        return self.tuned is not None and jax.default_backend() == "cpu"

    def _tuned_on_disk(self, key: str) -> bool:
        """Whether the tuned form for this key is in the disk cache (checked by a stat only where one can be)."""
        return self._tunable() and directory() is not None and self._path(key, True).is_file()

    def _path(self, key: str, tuned: bool = False) -> pathlib.Path:
        """The executable's file in the disk cache (a file that never exists when the cache is off)."""
        folder = directory() or pathlib.Path(os.devnull)
        return folder / f"{self.name}-{key}{'.tuned' if tuned else ''}.bin"

    def key(self, static, tree, leaves) -> str:
        """The executable's key: the process's fingerprint, the program, its static arguments and input types
        (remembered per input signature: the text and its hash took 0.1 ms a call)."""
        avals = tuple((tuple(leaf.shape), leaf.dtype, bool(getattr(leaf, "weak_type", False))) for leaf in leaves)
        layout = batch_layout(leaves)
        # the static values by their repr, as the key's text has them (1, 1.0 and True hash alike)
        static_text = repr(sorted(static.items()))
        signature = (static_text, tree, avals, jnp.result_type(float), layout)
        key = self._keys.get(signature)
        if key is None:
            text = repr((_fingerprint(), self.name, static_text, str(tree),
                         [(shape, str(dtype), weak) for shape, dtype, weak in avals],
                         str(jnp.result_type(float))) + (() if layout is None else (layout,)))
            key = self._keys[signature] = hashlib.sha256(text.encode()).hexdigest()[:40]
        return key

    def _split(self, args, kwargs):
        kwargs = dict(kwargs)
        static = {k: kwargs.pop(k) for k in self.static if k in kwargs}
        leaves, tree = jax.tree_util.tree_flatten((args, kwargs))
        return static, tree, [_canonical(leaf) for leaf in leaves]

    def cached(self, *args, tuned: bool = False, **kwargs) -> bool:
        """Whether an executable for these arguments is in memory or on disk (nothing is compiled); with
        `tuned=True`, whether its tuned form is on disk."""
        static, tree, leaves = self._split(args, kwargs)
        key = self.key(static, tree, leaves)
        if tuned:
            return self._tuned_on_disk(key)
        return key in self._executables or self._path(key).is_file() or self._tuned_on_disk(key)

    def compile_in_background(self, *args, **kwargs) -> bool:
        """Starts a detached, low-priority process that compiles this program's tuned form for these arguments'
        shapes into the disk cache (with the tuned form's flags added to its own XLA_FLAGS: only that process sees
        them), unless the program has no tuned form, the disk cache is off, the tuned form is there, or such a
        process already runs for this key. Returns whether one was started."""
        folder = directory()
        if folder is None or not self._tunable():
            return False
        static, tree, leaves = self._split(args, kwargs)
        key = self.key(static, tree, leaves)
        if self._tuned_on_disk(key):
            return False
        folder.mkdir(parents=True, exist_ok=True)
        marker = folder / f"{self.name}-{key}.compiling"
        try:  # one compiling process per key; a marker older than an hour is a process that died
            if marker.exists() and time.time() - marker.stat().st_mtime > 3600:
                marker.unlink(missing_ok=True)
            fd = os.open(marker, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
        except OSError:
            return False
        with os.fdopen(fd, "wb") as f:
            pickle.dump(dict(where=self.tuned[0], static=static, tree=tree, key=key, marker=str(marker),
                             avals=[(tuple(leaf.shape), str(leaf.dtype), bool(getattr(leaf, "weak_type", False)))
                                    for leaf in leaves]), f)
        env = dict(os.environ, XLA_FLAGS=" ".join([os.environ.get("XLA_FLAGS", ""), self.tuned[1]()]).strip(),
                   JTOTP_CACHE_DIR=str(folder))
        # the child lowers its own priority (a preexec_fn would run Python in a fork of this multithreaded process):
        # Linux's SCHED_IDLE runs it only on a core that nothing else wants, where there is one; else nice 19
        code = ("import os, sys; os.nice(19); hasattr(os, 'SCHED_IDLE') and os.sched_setscheduler(0, os.SCHED_IDLE, "
                "os.sched_param(0)); from jtotp import _cache; _cache._compile_from_spec(sys.argv[1])")

        def spawn():
            try:
                _BACKGROUND.append(subprocess.Popen([sys.executable, "-c", code, str(marker)], env=env,
                                                    start_new_session=True, stdin=subprocess.DEVNULL,
                                                    stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
            except BaseException:  # no process to end it: the marker would hold the key's compilation for an hour
                marker.unlink(missing_ok=True)
                raise

        # after this process's own compilations on threads (a gradient's pull-backs, which its step waits for):
        # beside them, even at the lowest priority, the child slowed a first gradient step by 1.2-1.3x (2 cores, ad hoc, session 30)
        busy = [thread for thread in _THREADS if thread.is_alive()]
        if busy:
            in_background([lambda: [thread.join() for thread in busy], spawn], "jtotp-deferred")
        else:
            spawn()
        return True

    def lower(self, *args, **kwargs):
        """`jax.jit(...).lower` of the program (with its compiler options), e.g. for memory analysis."""
        return self.jitted.lower(*args, **kwargs)

    def clear_cache(self) -> None:
        """Forgets the executables in memory (the disk's stay), e.g. after patching what the program traces."""
        self._executables.clear()
        self.jitted.clear_cache()
        self.nested.clear_cache()

    def _load_or_compile(self, key, args, kwargs, static, tuned_process: bool = False):
        """(executable, whether it is the tuned form): loaded from disk (the tuned form first), else compiled here
        and written; a program with a tuned form then starts its background compilation."""
        from jax.experimental import serialize_executable

        folder = directory()
        for tuned in ((True,) if tuned_process else (True, False) if self._tunable() else (False,)):
            path = self._path(key, tuned)
            if folder is not None and path.is_file():
                _prepare_custom_calls()
                try:
                    payload, in_tree, out_tree = pickle.loads(path.read_bytes())
                    return serialize_executable.deserialize_and_load(payload, in_tree, out_tree), tuned
                except Exception:  # a damaged or foreign file: compile again and replace it
                    path.unlink(missing_ok=True)
        exe = self.jitted.lower(*args, **kwargs, **static).compile()
        COMPILED.append(self.name)
        path = self._path(key, tuned_process)
        if folder is not None:
            try:
                blob = pickle.dumps(serialize_executable.serialize(exe))
                folder.mkdir(parents=True, exist_ok=True)
                with tempfile.NamedTemporaryFile(dir=folder, delete=False) as f:  # atomic: no half-written file
                    f.write(blob)
                os.replace(f.name, path)
            except Exception:  # an unwritable cache costs the next process a compilation, nothing more
                pass
            if not tuned_process:
                self.compile_in_background(*args, **kwargs, **static)
        return exe, tuned_process


def compiling() -> bool:
    """Whether a background compilation that this process started still runs (or waits to start)."""
    return (any(child.poll() is None for child in _BACKGROUND)
            or any(thread.is_alive() and thread.name == "jtotp-deferred" for thread in _THREADS))


def wait_compiled(timeout: float | None = None) -> bool:
    """Waits until the background compilations that this process started (the IPM's tuned form in processes of
    jtotp's own, a gradient's pull-backs through the spline and MJX on threads: `in_background`) have ended, at most `timeout` seconds; the
    next call then runs what they compiled. For benchmarks, and for deployments that warm a machine once.
    Returns whether none is still running."""
    end = None if timeout is None else time.monotonic() + timeout
    left = lambda: None if end is None else max(0.0, end - time.monotonic())
    for thread in list(_THREADS):  # first: a deferred start of a process is one of them
        thread.join(left())
    if any(thread.is_alive() for thread in _THREADS):
        return False
    for child in list(_BACKGROUND):
        try:
            child.wait(left())
        except subprocess.TimeoutExpired:
            return False
    return True


def in_background(jobs, name: str) -> None:
    """Runs the calls `jobs` (compilations: `Program.prepare`) one after another on a thread of this process,
    with float64 on; a job's error is dropped (the call that needs its program compiles it again and reports
    it). Not a daemon thread: the interpreter's exit waits for it, as one stopped inside XLA's compiler at exit
    aborts the process."""
    def run():
        for job in jobs:
            try:
                with jax.enable_x64(True):
                    job()
            except Exception:
                pass

    thread = threading.Thread(target=run, name=name)
    _THREADS.append(thread)
    thread.start()


def in_chunks(program, size: int, batched, *shared, **static):
    """program(*chunk, *shared, **static) for the arrays `batched` (n, ...) in calls of exactly `size` rows, the
    last chunk padded with copies of the input's first row: a row's outputs then depend on neither n nor (measured for the
    MJX, tests/test_shards.py) its place in a chunk or the other rows. On a CPU with several cores the chunks run
    on threads (XLA releases the GIL; one call keeps one core busy) and the outputs are read in place
    (`np.asarray`); else all are dispatched before the first is fetched.
    Returns the outputs' pytree as numpy arrays of n rows."""
    n = len(batched[0])
    pad = -n % size
    batched = [np.concatenate([a, np.repeat(a[:1], pad, 0)]) for a in batched]

    def part(i):
        with jax.enable_x64(True):  # a thread-local setting
            return program(*(a[i:i + size] for a in batched), *shared, **static)

    starts = range(0, n + pad, size)
    cpu = jax.default_backend() == "cpu"
    workers = min(len(starts), cpu_cores()) if cpu else 1
    read = lambda out: jax.tree_util.tree_map(np.asarray, out)
    if workers > 1:
        with concurrent.futures.ThreadPoolExecutor(workers) as pool:
            parts = list(pool.map(lambda i: read(part(i)), starts))
    else:
        parts = [part(i) for i in starts]
        parts = [read(p) for p in parts] if cpu else jax.device_get(parts)
    return jax.tree_util.tree_map(lambda *p: np.concatenate(p)[:n], *parts)


def cpu_cores() -> int:
    """The cores this process may run on (its affinity: a single-thread Ray actor or a pinned benchmark has one),
    not the machine's."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def batch_layout(leaves):
    """(devices, B) where the inputs are spread over the local devices: with several devices, by the leading
    axis B of the first array input, where B is a multiple of their number; None otherwise (one device)."""
    n = jax.local_device_count()
    batch = next((leaf.shape[0] for leaf in leaves if np.ndim(leaf) > 0), None)
    return None if n < 2 or batch is None or batch % n else (n, batch)


def _placed(leaves):
    """The inputs laid out as `batch_layout` says: arrays with the batch's leading axis split over the devices
    ("batch" of a one-axis mesh), the other arrays replicated; scalars as they are."""
    layout = batch_layout(leaves)
    if layout is None:
        return leaves
    mesh = jax.sharding.Mesh(np.array(jax.local_devices()), ("batch",))
    split, whole = (jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec(*spec)) for spec in (("batch",), ()))
    return [leaf if np.ndim(leaf) == 0 else jax.device_put(leaf, split if leaf.shape[0] == layout[1] else whole)
            for leaf in leaves]


def _canonical(leaf):
    """An input as the executable takes it: arrays as they are (numpy ones are transferred by the call itself: no
    conversion program to compile, which jax 0.12 compiled again after a host callback), Python numbers as numpy
    scalars of jax's dtype for them. Never a jax operation: inside a host callback (the IPM under `motion_time`)
    one waited for the computation that called back, and the process hung."""
    return leaf if isinstance(leaf, (jax.Array, np.ndarray)) else np.asarray(leaf, jnp.result_type(leaf))


@functools.lru_cache(maxsize=1)
def _prepare_custom_calls() -> None:
    """jaxlib initialises its LAPACK kernels (the linear solve of the gradient's spline pull-back) when it first
    lowers a linear-algebra op;
    a loaded executable calls them without lowering anything, which crashed a fresh process. Lowering one small
    solve (no compilation) initialises them."""
    jax.jit(jnp.linalg.solve).lower(jnp.eye(2), jnp.ones(2))


def _compile_from_spec(marker: str) -> None:
    """The background process of `Program.compile_in_background`: rebuilds inputs of the recorded shapes and
    dtypes (weak-typed scalars from Python numbers, as the caller's were), compiles into the disk cache."""
    import importlib

    spec = pickle.loads(pathlib.Path(marker).read_bytes())
    try:
        module, attr = spec["where"].split(":")
        program = getattr(importlib.import_module(module), attr)
        with jax.enable_x64(True):
            leaves = [(0 if "int" in dtype else 0.0) if weak and shape == () else jnp.zeros(shape, dtype)
                      for shape, dtype, weak in spec["avals"]]
            args, kwargs = jax.tree_util.tree_unflatten(spec["tree"], leaves)
            static, tree, flat = program._split(args, {**kwargs, **spec["static"]})
            key = program.key(static, tree, flat)
            if key == spec["key"] and not program._path(key, True).is_file():  # else jtotp or jax changed under it
                args, kwargs = jax.tree_util.tree_unflatten(tree, _placed(flat))  # laid out as the caller's
                program._load_or_compile(key, args, kwargs, static, tuned_process=True)
    finally:
        pathlib.Path(marker).unlink(missing_ok=True)
