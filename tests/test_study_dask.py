"""The Dask backend: a LocalCluster of 2 worker processes gives the local run's results, also
when a worker is killed mid-study; an unreachable scheduler is a clean error (a refused port
at once)."""

import os
import signal
import subprocess
import sys
import threading
import time

import pandas as pd
import pytest

distributed = pytest.importorskip("dask.distributed")

import jfdi  # noqa: E402

STUDY = """
name = "dask_small"
model = "dc_motor"
t_end = 20.0
dt = 0.01
max_step = 0.01
scenarios = 192
chunk = 16
seed = 5
healthy_fraction = 0.5

[faults]
magnitude = {low = 0.1, high = 0.5, symmetric = true}
onset = [2.0, 12.0]

[noise]
sigma = [0.0, 0.001]

[detector]
calibration = 32
window = 1.0
"""


@pytest.fixture(scope="module")
def study_file(tmp_path_factory):
    p = tmp_path_factory.mktemp("dask") / "study.toml"
    p.write_text(STUDY)
    return p


@pytest.fixture(scope="module")
def local_result(study_file, tmp_path_factory):
    out = tmp_path_factory.mktemp("local") / "out"
    jfdi.run_study(study_file, out, progress=False, log=lambda *a: None)
    return pd.read_parquet(out / "scenarios.parquet")


@pytest.fixture(scope="module")
def cluster():
    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None
    ) as c:
        yield c


def test_distributed_equals_local(study_file, local_result, cluster, tmp_path):
    out = tmp_path / "out"
    jfdi.run_study(
        study_file, out, scheduler=cluster.scheduler_address, progress=False, log=lambda *a: None
    )
    got = pd.read_parquet(out / "scenarios.parquet")
    pd.testing.assert_frame_equal(got, local_result)  # float64: bit-for-bit
    assert len(list((out / "chunks").glob("chunk-*.parquet"))) == 12


def test_worker_killed_mid_study(study_file, local_result, cluster, tmp_path):
    out = tmp_path / "out"
    client = distributed.Client(cluster.scheduler_address)
    pids = list(client.run(os.getpid).values())
    errors = []

    def run():
        try:
            jfdi.run_study(
                study_file,
                out,
                scheduler=cluster.scheduler_address,
                progress=False,
                log=lambda *a: None,
            )
        except Exception as e:  # reported below
            errors.append(e)

    th = threading.Thread(target=run)
    th.start()
    deadline = time.time() + 300
    while time.time() < deadline and not list((out / "chunks").glob("chunk-*.parquet")):
        time.sleep(0.05)
    os.kill(pids[0], signal.SIGKILL)  # the nanny starts a new worker; its tasks move
    th.join(600)
    client.close()
    assert not errors, errors
    got = pd.read_parquet(out / "scenarios.parquet")
    pd.testing.assert_frame_equal(got, local_result)


def test_unreachable_scheduler_is_a_clean_error(study_file, tmp_path):
    out = tmp_path / "never"
    t = time.perf_counter()
    p = subprocess.run(
        [
            sys.executable,
            "-m",
            "jfdi._cli",
            "run",
            str(study_file),
            "--out",
            str(out),
            "--scheduler",
            "tcp://127.0.0.1:9",
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert p.returncode == 2, p.stderr
    assert "Traceback" not in p.stderr and len(p.stderr.strip().splitlines()) == 1
    assert "scheduler" in p.stderr
    assert time.perf_counter() - t < 60
    assert not out.exists()


def test_refused_port_fails_before_the_client_waits():
    """A ``tcp://`` port that refuses connections is refused at once (the client alone would
    retry it until its timeout); a listening port passes the probe; other schemes are left
    to the client."""
    import socket

    from jfdi._study.executors import _probe

    with socket.socket() as s:  # a port just freed: nothing listens there
        s.bind(("127.0.0.1", 0))
        free = s.getsockname()[1]
    with pytest.raises(ConnectionRefusedError):
        _probe(f"tcp://127.0.0.1:{free}")
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        _probe(f"tcp://127.0.0.1:{s.getsockname()[1]}")
        _probe(f"127.0.0.1:{s.getsockname()[1]}")  # tcp by default
    _probe("inproc://nowhere")  # not probed
