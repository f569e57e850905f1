"""`furrow batch --scheduler` on a real dask cluster (a `dask scheduler` and two `dask worker`
processes on 127.0.0.1), with one worker killed while it works.

Six short simulated runs are given as the simulator's ``DIR/run.mcap``, so the runs are named
by their folders. Dask reschedules the lost task on the other worker; the batch finishes with
every run done once, each output folder whole (the atomic output), and no half-written one.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest

pytestmark = pytest.mark.slow

ROUTES = ("train-ploughed", "train-dirt-road", "train-gravel")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _simulate(args: tuple[str, int, Path]) -> Path:
    from furrow.jobs.simulate import simulate

    route, seed, folder = args
    return simulate(route, seed, folder, duration_s=8.0, images=False).out_dir


@pytest.fixture(scope="module")
def six_sims(tmp_path_factory) -> list[Path]:
    root = tmp_path_factory.mktemp("sims")
    jobs = [(r, 200 + k, root / f"{r}-{k}") for r in ROUTES for k in range(2)]
    return [_simulate(j) / "run.mcap" for j in jobs]


def _state(pid: int) -> str:
    stat = Path(f"/proc/{pid}/stat").read_text()
    return stat[stat.rindex(")") + 2]


def _dask(*args: str, log: Path) -> subprocess.Popen:
    exe = Path(sys.executable).with_name("dask")
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
    return subprocess.Popen(
        [str(exe), *args], stdout=log.open("w"), stderr=subprocess.STDOUT, env=env
    )


@pytest.mark.parametrize("reaped", [True, False], ids=["reaped", "zombie"])
def test_batch_survives_a_killed_worker(six_sims, tmp_path, reaped):
    """The killed worker is either reaped at once (its pid is gone) or left a zombie, which
    still answers kill(pid, 0): the retried run must take its folder over either way."""
    from dask.distributed import Client

    port = _free_port()
    address = f"tcp://127.0.0.1:{port}"
    procs = [
        _dask(
            "scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard",
            "--dashboard-address", "127.0.0.1:0",  # its HTTP server binds 8787 even without one
            log=tmp_path / "scheduler.log",
        )
    ]  # fmt: skip
    try:
        for k in range(2):
            procs.append(
                _dask(
                    "worker", address, "--nthreads", "1", "--no-nanny", "--no-dashboard",
                    "--name", f"w{k}", log=tmp_path / f"worker{k}.log",
                )
            )  # fmt: skip
        client = Client(address, timeout="60s")
        client.wait_for_workers(2, timeout=120)
        pids = client.run(os.getpid)  # worker address -> pid

        out = tmp_path / "batch"
        env = {**os.environ, "COLUMNS": "200"}
        batch = subprocess.Popen(
            [sys.executable, "-m", "furrow.cli", "batch", *map(str, six_sims), "--out",
             str(out), "--scheduler", address],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
        )  # fmt: skip
        killed = None
        deadline = time.monotonic() + 300
        while killed is None and time.monotonic() < deadline and batch.poll() is None:
            busy = [w for w, tasks in client.processing().items() if tasks]
            if busy:  # a worker is running a task: kill it mid-run
                time.sleep(1.0)
                killed = busy[0]
                os.kill(pids[killed], signal.SIGKILL)
                worker = next(p for p in procs if p.pid == pids[killed])
                if reaped:
                    worker.wait(timeout=30)
                else:  # nobody waits for it: a zombie until the end of the test
                    deadline_z = time.monotonic() + 10
                    while _state(worker.pid) != "Z" and time.monotonic() < deadline_z:
                        time.sleep(0.02)
                    assert _state(worker.pid) == "Z"
            time.sleep(0.2)
        assert killed is not None, "no worker ever took a task"
        stdout, stderr = batch.communicate(timeout=900)
        client.close()
    finally:
        for p in procs:
            if p.poll() is None:
                p.terminate()
        for p in procs:
            try:
                p.wait(timeout=30)
            except subprocess.TimeoutExpired:
                p.kill()

    assert batch.returncode == 0, stderr[-3000:]
    names = [p.parent.name for p in six_sims]
    summary = pd.read_csv(out / "summary.csv")
    assert summary["run"].tolist() == names
    assert summary["status"].tolist() == ["ok"] * 6
    assert summary["input"].tolist() == [str(p) for p in six_sims]
    for name, inp in zip(names, six_sims, strict=True):
        folder = out / name
        assert {"metrics.json", "patches.csv", "states.csv", "trajectory_tum.txt"} <= {
            p.name for p in folder.iterdir()
        }
        metrics = json.loads((folder / "metrics.json").read_text())
        assert metrics["input"] == str(inp)
    # nothing half-written in place: only the six folders and the summaries
    visible = sorted(p.name for p in out.iterdir() if not p.name.startswith("."))
    assert visible == sorted([*names, "summary.csv", "summary.md"])
