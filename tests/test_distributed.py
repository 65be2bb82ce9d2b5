"""jtotp on Ray (`jtotp.distributed`) against `jtotp.retime` in this process: equal motion times (1e-12) and
statuses for 64 bundled-robot paths, with per-path limits and a NaN path; a shard that ends its Ray worker once;
a node of a two-node cluster removed mid-run. The Ray workers keep jtotp's compiled programs in a cache of the
test's own (each new worker then loads them instead of compiling)."""

import dataclasses
import os
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

import jtotp
from jtotp.examples import example_paths
from reference import spline_derivatives

ray = pytest.importorskip("ray")
from jtotp import distributed  # noqa: E402

N_GRID = 30
# HiGHS here and in the shards: with backend=None the workers, which keep a disk cache, would take the IPM once a
# background process had compiled its tuned form, and the reference (no disk cache in the suite) HiGHS
KW = dict(n_grid=N_GRID, backend="highs")


@dataclasses.dataclass(frozen=True)
class EndsItsWorkerOnce(jtotp.HighsBackend):
    """HiGHS, except that the first LP anywhere ends its process (os._exit), once: `marker` is created then."""

    marker: str = ""

    def model(self, *args):
        try:
            os.close(os.open(self.marker, os.O_CREAT | os.O_EXCL))
        except FileExistsError:
            return super().model(*args)
        os._exit(1)


@dataclasses.dataclass(frozen=True)
class Announces(jtotp.HighsBackend):
    """HiGHS, writing a file named after its process into `folder` at each LP (which processes are solving)."""

    folder: str = ""

    def model(self, *args):
        open(os.path.join(self.folder, str(os.getpid())), "a").close()
        return super().model(*args)


ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])  # the backends above travel to the workers


@pytest.fixture(scope="module")
def robot():
    return jtotp.Robot.default()


@pytest.fixture(scope="module")
def paths():
    w = np.concatenate([example_paths()] * 4)  # 64 paths
    w = w + np.random.default_rng(0).normal(0, 0.05, w.shape)
    w[5, 2, 3] = np.nan  # a bad path in the first shard
    return w


@pytest.fixture(scope="module")
def limits(robot, paths):
    """Per-path velocity limits (64, 7): each shard takes its rows."""
    return robot.limits.replace(velocity=robot.limits.velocity * np.linspace(0.5, 1.0, len(paths))[:, None])


@pytest.fixture(scope="module")
def local(robot, paths, limits):
    return jtotp.retime(paths, limits, robot=robot, **KW)


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    return str(tmp_path_factory.mktemp("jtotp-cache"))


@pytest.fixture(scope="module")
def one_node(cache):
    ray.init(num_cpus=2, include_dashboard=False, runtime_env={"env_vars": {"JTOTP_CACHE_DIR": cache}})
    yield
    distributed.release()
    ray.shutdown()


def assert_equal(res, ref):
    assert len(res) == len(ref)
    np.testing.assert_array_equal(res.status, ref.status)
    np.testing.assert_allclose(res.duration, ref.duration, rtol=0, atol=1e-12)
    assert res.message == ref.message
    np.testing.assert_allclose(res.x, ref.x, rtol=0, atol=1e-9)


def test_retime_ray_equals_local(one_node, robot, paths, limits, local):
    res = distributed.retime_ray(paths, limits, robot=robot, shard=16, **KW)
    assert_equal(res, local)
    assert res.robot is robot
    np.testing.assert_array_equal(res.limits.velocity, limits.velocity)
    assert res.status[5] == jtotp.Status.INVALID_INPUT and res.message[5] == "waypoints contain NaN or inf"
    assert np.sum(res.ok) == 63  # the bad path is isolated: every other path is OK


def test_a_shard_that_ends_its_worker(one_node, robot, paths, limits, local, tmp_path):
    marker = tmp_path / "ended"
    res = distributed.retime_ray(paths, limits, robot=robot, shard=16, **dict(KW, backend=EndsItsWorkerOnce(marker=str(marker))))
    assert marker.exists()  # a worker did end, once
    assert_equal(res, local)


def test_retime_dataset_equals_local(one_node, robot, paths, limits):
    """Ragged W (some rows have a waypoint fewer), limits per row as columns, an id column passed through."""
    short = paths[:, [0, 1, 2, 4, 5]]
    acc = robot.limits.acceleration * np.linspace(0.6, 1.0, len(paths))[:, None]
    limits = limits.replace(acceleration=(-acc, 1.5 * acc))  # asymmetric, per row: lower_/upper_ columns
    rows = [dict(id=i, velocity=limits.velocity[i], lower_acceleration=-acc[i], upper_acceleration=1.5 * acc[i],
                 waypoints=short[i] if i % 3 == 0 else paths[i]) for i in range(len(paths))]
    ds = ray.data.from_items(rows[::-1], override_num_blocks=4)  # out of order: results join back by id
    out = distributed.retime_dataset(ds, robot.limits, robot=robot, batch_size=16, actors=2, rate_hz=100.0,
                                     **KW).take_all()
    assert sorted(o["id"] for o in out) == list(range(len(paths)))
    by_id = {o["id"]: o for o in out}
    for group in (np.arange(0, 64, 3), np.setdiff1d(np.arange(64), np.arange(0, 64, 3))):
        w = short[group] if group[0] == 0 else paths[group]
        ref = jtotp.retime(w, limits.take(group), robot=robot, **KW)
        got = [by_id[i] for i in group]
        np.testing.assert_array_equal([o["status"] for o in got], ref.status)
        np.testing.assert_allclose([o["duration"] for o in got], ref.duration, rtol=0, atol=1e-12)
        assert tuple(o["message"] for o in got) == ref.message
        np.testing.assert_allclose(np.stack([o["x"] for o in got]), ref.x, rtol=0, atol=1e-9)
        k = int(np.flatnonzero(ref.ok)[0])
        np.testing.assert_allclose(got[k]["q"], ref[k].sample(100.0).q, rtol=0, atol=1e-12)
        np.testing.assert_array_equal(got[k]["velocity"], limits.velocity[group[k]])  # passed through
    assert by_id[5]["status_name"] == "INVALID_INPUT" and len(by_id[5]["q"]) == 0


def test_without_ray_the_error_says_what_to_install():
    code = ("import sys; sys.modules['ray'] = None\nimport numpy as np, jtotp\nfrom jtotp import distributed\n"
            "try:\n    distributed.retime_ray(np.zeros((2, 3, 1)), jtotp.Limits(velocity=1.0))\n"
            "except ImportError as e:\n    print(e)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.stdout.strip() == 'jtotp.distributed needs Ray: pip install "jtotp[ray]"', out.stderr[-2000:]


def test_cli_on_ray(one_node, robot, paths, tmp_path):
    """`jtotp retime 'in/*.parquet' --ray --out folder/` (Parquet lists of lists in, an id column kept) and an npz
    input with --ray, against `jtotp.retime`."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    from jtotp.cli import main

    w = paths[:8]
    ref = jtotp.retime(w, robot.limits, robot=robot, **KW)
    (tmp_path / "in").mkdir()
    for part in (0, 1):
        rows = range(4 * part, 4 * part + 4)
        pq.write_table(pa.table({"id": list(rows), "waypoints": [w[i].tolist() for i in rows]}),
                       tmp_path / "in" / f"part{part}.parquet")
    common = ["--robot", "default", "--n-grid", str(N_GRID), "--no-dense-check", "--backend", "highs", "--ray"]
    assert main(["retime", str(tmp_path / "in" / "*.parquet"), *common, "--out", str(tmp_path / "out")]) == 1
    got = pq.read_table(tmp_path / "out").to_pydict()
    order = np.argsort(got["id"])
    np.testing.assert_allclose(np.array(got["duration"])[order], ref.duration, rtol=0, atol=1e-12)
    assert [got["status_name"][i] for i in order] == [jtotp.Status(int(v)).name for v in ref.status]
    np.savez(tmp_path / "in.npz", waypoints=w)
    assert main(["retime", str(tmp_path / "in.npz"), *common, "--out", str(tmp_path / "out.npz")]) == 1
    with np.load(tmp_path / "out.npz") as f:
        np.testing.assert_allclose(f["duration"], np.where(ref.ok, ref.duration, np.nan), rtol=0, atol=1e-12)


def test_node_removed_mid_run(one_node, robot, paths, limits, local, cache, tmp_path):
    """Two nodes of one CPU, an actor on each; the worker node goes while both are solving. Its calls in flight
    fail (ActorUnavailableError or ActorDiedError), its actor cannot come back (no CPU left), and the head's actor
    runs its shards again: the result equals the local one."""
    from ray.cluster_utils import Cluster

    distributed.release()
    ray.shutdown()
    cluster = Cluster(initialize_head=True, head_node_args=dict(num_cpus=1, include_dashboard=False))
    try:
        node = cluster.add_node(num_cpus=1)
        ray.init(address=cluster.address, runtime_env={"env_vars": {"JTOTP_CACHE_DIR": cache}})
        cluster.wait_for_nodes()
        solving = tmp_path / "solving"
        solving.mkdir()

        def remove_when_both_solve():
            while len(os.listdir(solving)) < 2:
                time.sleep(0.05)
            cluster.remove_node(node)

        remover = threading.Thread(target=remove_when_both_solve, daemon=True)
        remover.start()
        res = distributed.retime_ray(paths, limits, robot=robot, shard=8, actors=2,
                                     **dict(KW, backend=Announces(folder=str(solving))))
        remover.join(timeout=60)
        assert not remover.is_alive() and len(ray.nodes()) == 2 and sum(n["Alive"] for n in ray.nodes()) == 1
        assert_equal(res, local)
    finally:
        distributed.release()
        ray.shutdown()
        cluster.shutdown()


# moving ends (issue 27): six small 3-joint paths without a robot, shards of 4 (a boundary inside the batch)
ENDS_LIMITS = jtotp.Limits(velocity=2.0, acceleration=10.0, jerk=200.0)


@pytest.fixture(scope="module")
def ends_paths():
    w = np.cumsum(np.random.default_rng(2).uniform(0.1, 0.4, (6, 5, 3)), axis=1)
    w[1, 2, 0] = np.nan  # invalid: its moving end is not checked, as in retime
    unit = np.zeros((len(w), 2, 3))  # the tangent's direction at s = 0 and s = 1
    for i in np.flatnonzero(np.all(np.isfinite(w), axis=(1, 2))):
        d = spline_derivatives(w[i], np.array([0.0, 1.0]))[1]
        unit[i] = d / np.linalg.norm(d, axis=1, keepdims=True)
    return w, unit


def test_retime_ray_with_moving_ends_equals_local(one_node, ends_paths):
    """Per-path start speeds (some paths at rest) and end velocities (some rows zero), sliced with their paths
    into shards of 4 and of 5, against `jtotp.retime` of the whole batch; then one speed for every path; then
    per-path start accelerations (from rest) in shards of 3."""
    w, unit = ends_paths
    kw = dict(n_grid=N_GRID, backend="highs")
    cases = [dict(start_speed=np.array([0.3, 0.5, 0.0, 0.2, 0.0, 0.4]),
                  end_velocity=np.array([0.2, 0.3, 0.0, 0.0, 0.1, 0.0])[:, None] * unit[:, 1]),
             dict(end_speed=0.25, start_velocity=0.1 * unit[:, 0]),
             dict(start_acceleration=2.0 * unit[:, 0], end_speed=0.2)]  # from rest, accelerating along the path
    for ends, shard in zip(cases, (4, 5, 3)):
        ref = jtotp.retime(w, ENDS_LIMITS, **kw, **ends)
        assert ref.status[1] == jtotp.Status.INVALID_INPUT and np.sum(ref.ok) == 5, ref.message
        res = distributed.retime_ray(w, ENDS_LIMITS, shard=shard, **kw, **ends)
        np.testing.assert_array_equal(res.status, ref.status)
        assert res.message == ref.message
        np.testing.assert_allclose(res.duration[ref.ok], ref.duration[ref.ok], rtol=1e-9, atol=0)
        np.testing.assert_allclose(res.x[:, [0, -1]], ref.x[:, [0, -1]], rtol=1e-12, atol=0)  # the given ends
    rest = jtotp.retime(w, ENDS_LIMITS, **kw)
    assert np.all(ref.duration[ref.ok] < rest.duration[ref.ok])  # the ends do move


def test_retime_ray_refuses_a_bad_end_before_sending(ends_paths, monkeypatch):
    """A velocity off its path's tangent (path 4, in the second shard), or another bad end state: the ValueError
    of `jtotp.retime` for the whole batch, raised before Ray is even reached."""
    w, unit = ends_paths
    monkeypatch.setattr(distributed, "connect", lambda *a: pytest.fail("retime_ray reached Ray"))
    bad = 0.1 * unit[:, 0]
    bad[4] = [0.1, 0.0, 0.0]
    with pytest.raises(ValueError) as local:
        jtotp.retime(w, ENDS_LIMITS, n_grid=N_GRID, start_velocity=bad)
    assert "start_velocity of path 4 is" in str(local.value) and "degrees" in str(local.value)
    with pytest.raises(ValueError) as ray_error:
        distributed.retime_ray(w, ENDS_LIMITS, shard=4, n_grid=N_GRID, start_velocity=bad)
    assert str(ray_error.value) == str(local.value)
    for ends, match in ((dict(start_speed=[0.1, 0.2]), r"one per path \(6,\)"),
                        (dict(end_speed=-1.0), "end_speed must be finite and >= 0"),
                        (dict(start_speed=0.1, start_velocity=unit[:, 0]), "give one of them")):
        with pytest.raises(ValueError, match=match):
            jtotp.retime(w, ENDS_LIMITS, n_grid=N_GRID, **ends)
        with pytest.raises(ValueError, match=match):
            distributed.retime_ray(w, ENDS_LIMITS, n_grid=N_GRID, **ends)
    off = 2.0 * unit[:, 0]
    off[3] = [0.0, 2.0, 0.0]  # an acceleration from rest off path 3's tangent
    with pytest.raises(ValueError) as local:
        jtotp.retime(w, ENDS_LIMITS, n_grid=N_GRID, start_acceleration=off)
    assert "start_acceleration of path 3 is not an acceleration along the path" in str(local.value)
    with pytest.raises(ValueError) as ray_error:
        distributed.retime_ray(w, ENDS_LIMITS, shard=4, n_grid=N_GRID, start_acceleration=off)
    assert str(ray_error.value) == str(local.value)


def test_retime_dataset_with_moving_ends(one_node, ends_paths):
    """Per-row start speeds and start accelerations as columns (some speeds 0: at rest) and one end speed for
    every row as a keyword, against `jtotp.retime`; a per-row array as a keyword is refused (rows have no fixed order)."""
    w, unit = ends_paths
    start = np.array([0.3, 0.5, 0.0, 0.2, 0.0, 0.4])
    accel = np.zeros((len(w), 3))  # per-row start accelerations along the path: q'' sdot^2 + q' sddot
    for i in np.flatnonzero(np.all(np.isfinite(w), axis=(1, 2))):
        _, dq, ddq = spline_derivatives(w[i], np.array([0.0]))
        accel[i] = ddq[0] * (start[i] / np.linalg.norm(dq[0])) ** 2 + dq[0] * 0.5
    ds = ray.data.from_items([dict(id=i, start_speed=start[i], start_acceleration=accel[i], waypoints=w[i])
                              for i in range(len(w))][::-1], override_num_blocks=2)
    out = distributed.retime_dataset(ds, ENDS_LIMITS, batch_size=4, actors=1, n_grid=N_GRID, end_speed=0.25,
                                     backend="highs").take_all()
    got = sorted(out, key=lambda o: o["id"])
    ref = jtotp.retime(w, ENDS_LIMITS, n_grid=N_GRID, backend="highs", start_speed=start, end_speed=0.25,
                       start_acceleration=accel)
    assert np.sum(ref.ok) == 5 and np.all(ref.end_sddot[ref.ok, 0] > 0.4), ref.message  # they do accelerate
    np.testing.assert_array_equal([o["status"] for o in got], ref.status)
    np.testing.assert_allclose([o["duration"] for o in got], ref.duration, rtol=1e-9, atol=0)
    np.testing.assert_array_equal([o["start_speed"] for o in got], start)  # passed through
    with pytest.raises(ValueError, match="per-row values come as a column 'start_speed'"):
        distributed.retime_dataset(ds, ENDS_LIMITS, start_speed=start)


def test_cli_on_ray_with_moving_ends(one_node, ends_paths, tmp_path):
    """`jtotp retime in.npz --ray --start-speed V --end-speed V` against `jtotp.retime` (exit 1: the NaN path)."""
    from jtotp.cli import main

    w, _ = ends_paths
    np.savez(tmp_path / "in.npz", waypoints=w)
    assert main(["retime", str(tmp_path / "in.npz"), "--velocity", "2", "--acceleration", "10", "--jerk", "200",
                 "--n-grid", str(N_GRID), "--no-dense-check", "--backend", "highs", "--ray", "--start-speed", "0.3",
                 "--end-speed", "0.2", "--out", str(tmp_path / "out.npz")]) == 1
    ref = jtotp.retime(w, ENDS_LIMITS, n_grid=N_GRID, backend="highs", start_speed=0.3, end_speed=0.2)
    with np.load(tmp_path / "out.npz") as f:
        np.testing.assert_allclose(f["duration"], np.where(ref.ok, ref.duration, np.nan), rtol=1e-9, atol=0)
        np.testing.assert_array_equal(f["status"], ref.status)
