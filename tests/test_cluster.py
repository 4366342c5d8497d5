"""Precomputation on a Dask cluster: the same file as one process, a lost worker, resume, clean errors."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

pytest.importorskip("distributed")

from allfreq import cluster  # noqa: E402
from allfreq.errors import AllfreqError  # noqa: E402
from allfreq.precompute import Settings, precompute  # noqa: E402
from allfreq.prt import read_prt  # noqa: E402

from conftest import run_cli  # noqa: E402

#: A small scene with every pass: the knot and a coarse floor (refined up to the budget), with the bounce pass.
SCENE = "builtin:demo?vertices=1200&floor=400"
SETTINGS = dict(cube=16, chunk=128, max_vertices=5000, bounce_rays=64)
ARRAYS = ("index", "value", "energy", "visibility", "tint", "scale")


def same_transport(a, b) -> None:
    """Every stored array bit for bit: the chunks do not depend on where they ran, and are assembled in order."""
    for name in ("vertices", "normals", "tangents", "faces"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    assert len(a.objects) == len(b.objects)
    for oa, ob in zip(a.objects, b.objects, strict=True):
        for name in ARRAYS:
            x, y = getattr(oa, name), getattr(ob, name)
            assert (x is None) == (y is None), name
            if x is not None:
                assert x.dtype == y.dtype and np.array_equal(x, y), (oa.meta["name"], name)


@pytest.fixture(scope="module")
def single(tmp_path_factory):
    out = tmp_path_factory.mktemp("single") / "s.prt"
    precompute(SCENE, out, Settings(**SETTINGS), quiet=True)
    return read_prt(out)


@pytest.fixture(scope="module")
def local_cluster():
    from dask.distributed import Client, LocalCluster

    c = LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None, silence_logs=50)
    client = Client(c)
    yield c, client
    client.close()
    c.close()


def test_two_processes_write_the_single_process_file(tmp_path, single, local_cluster):
    c, _ = local_cluster
    out = tmp_path / "c.prt"
    prt = precompute(SCENE, out, Settings(**SETTINGS), quiet=True, scheduler=c.scheduler_address)
    back = read_prt(out)
    same_transport(back, single)
    info = back.stats["cluster"]
    assert info["workers"] == 2 and info["chunks"] >= 20
    assert "cluster" in prt.stats and back.stats["refine_passes"] == single.stats["refine_passes"] > 0


def test_the_context_reaches_each_worker_once(local_cluster):
    """Twenty tasks see one copy of the broadcast context per worker process, not one per task."""
    c, _ = local_cluster
    runner = cluster.DaskRunner(c.scheduler_address)
    try:
        seen = []
        runner.map(_where_am_i, {"payload": np.zeros(100_000)}, range(20), lambda i, r: seen.append(r))
    finally:
        runner.close()
    copies = {(int(r["pid"]), int(r["ctx"])) for r in seen}
    assert len(seen) == 20 and len(copies) <= 2
    assert runner.bytes_sent < 2 * 800_000  # the context once (pickled), not 20 times


def _where_am_i(ctx, item):
    return {"pid": np.int64(os.getpid()), "ctx": np.int64(id(ctx)), "item": np.int64(item)}


def test_unreachable_scheduler_is_one_line(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("ALLFREQ_DASK_TIMEOUT", "1")
    out = tmp_path / "o.prt"
    code, _, err = run_cli(["precompute", "builtin:sphere?vertices=100", "--material", "diffuse", "--out", str(out),
                            "--scheduler", "tcp://127.0.0.1:9", "--quiet"], capsys)
    assert code == 2 and len(err.strip().splitlines()) == 1 and "cannot reach the Dask scheduler" in err, err
    assert not out.exists() and not out.with_name("o.prt.partial").exists()
    code, _, err = run_cli(["precompute", "builtin:sphere?vertices=100", "--material", "diffuse", "--out", str(out),
                            "--scheduler", "tcp://127.0.0.1:9", "--workers", "2"], capsys)
    assert code == 2 and "give one of them" in err


class _Client:
    def __init__(self, answers):
        self.answers = answers

    def run(self, fn, on_error="raise"):
        return self.answers

    def close(self):
        pass


def test_a_worker_without_allfreq_is_one_line():
    runner = cluster.DaskRunner.__new__(cluster.DaskRunner)
    runner.cluster, runner.address = None, "tcp://x:8786"
    runner.client = _Client({"tcp://w1:1": cluster.probe(), "tcp://w2:1": ModuleNotFoundError("No module 'allfreq'")})
    with pytest.raises(AllfreqError, match="tcp://w2:1 cannot import allfreq"):
        runner._check_workers()
    runner.client = _Client({"tcp://w1:1": "0.0.1"})
    with pytest.raises(AllfreqError, match="has allfreq 0.0.1"):
        runner._check_workers()


def test_an_interrupted_cluster_run_resumes(tmp_path, single):
    """``--workers 2`` interrupted (SIGINT, exit 130) after a few chunks; the same command continues."""
    out = tmp_path / "r.prt"
    partial = out.with_name("r.prt.partial")
    args = [sys.executable, "-m", "allfreq", "precompute", SCENE, "--out", str(out), "--quiet", "--workers", "2",
            "--cube", "16", "--chunk", "128", "--max-vertices", "5000", "--bounce-rays", "64"]
    proc = subprocess.Popen(args, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 120
    while time.time() < deadline and len(list(partial.glob("chunk_*.npz"))) < 4 and proc.poll() is None:
        time.sleep(0.05)
    if proc.poll() is not None:
        pytest.skip("the run finished before it could be interrupted")
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    if proc.returncode == 0 and out.exists() and not partial.exists():
        # seen once in a full suite on 2 busy cores: this process stalled between its look at the chunks and the
        # signal, and the run had written its file and was shutting its cluster down when the signal came
        pytest.skip("the run finished as the interrupt arrived")
    assert proc.returncode == 130, err
    saved = len(list(partial.glob("chunk_*.npz")))
    assert saved >= 4 and not out.exists()
    r = subprocess.run(args, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    back = read_prt(out)
    assert back.stats["resumed"] and not partial.exists()
    same_transport(back, single)


def test_a_lost_worker_still_gives_the_same_file(tmp_path, single, local_cluster):
    """One of the two workers is killed mid-run (SIGKILL); Dask runs its chunks elsewhere."""
    c, client = local_cluster
    out = tmp_path / "k.prt"
    partial = out.with_name("k.prt.partial")
    result: dict = {}

    def run():
        try:
            precompute(SCENE, out, Settings(**SETTINGS), quiet=True, scheduler=c.scheduler_address)
        except BaseException as exc:  # noqa: BLE001 - reported by the assertion below
            result["error"] = exc

    t = threading.Thread(target=run)
    t.start()
    deadline = time.time() + 120
    while time.time() < deadline and len(list(partial.glob("chunk_*.npz"))) < 3 and t.is_alive():
        time.sleep(0.05)
    if not t.is_alive():
        pytest.skip("the run finished before a worker could be killed")
    pids = client.run(os.getpid)
    victim = sorted(pids.values())[0]
    os.kill(victim, signal.SIGKILL)
    t.join(timeout=600)
    assert not t.is_alive() and "error" not in result, result
    same_transport(read_prt(out), single)
    assert victim not in client.run(os.getpid).values()  # it really died (its nanny started another)
