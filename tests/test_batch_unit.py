"""The batch runner with a stand-in task (the end-to-end batch test uses the real pipeline)."""

import json
import logging
import socket
import warnings

from furrow.config import FurrowConfig, config_hash
from furrow.errors import ReaderError
from furrow.io import input_checksum
from furrow.jobs.batch import local_cluster, run_batch


def _task(inp, out_dir, config, model_dir):
    text = inp.read_text()
    if text.startswith("corrupt"):
        raise ReaderError(f"{inp}: corrupt bag; re-record it")
    out_dir.mkdir(parents=True, exist_ok=True)
    figures = {"length": len(text)}
    (out_dir / "metrics.json").write_text(
        json.dumps(
            {
                "config_hash": config_hash(config),
                "input_checksum": input_checksum(inp),
                "key_figures": figures,
            }
        )
    )
    return figures


def test_batch_isolates_failures_and_resumes(tmp_path, caplog):
    caplog.set_level(logging.INFO, logger="furrow.jobs.batch")
    inputs = []
    for i, body in enumerate(["aa", "bbb", "corrupt!", "c"]):
        p = tmp_path / f"run{i}.bag"
        p.write_text(body)
        inputs.append(p)
    out = tmp_path / "out"
    seen = []
    res = run_batch(
        inputs,
        out,
        task=_task,
        workers=1,
        processes=False,
        on_progress=lambda it, d, n: seen.append((it.run, d, n)),
    )
    assert [i.status for i in res.items] == ["ok", "ok", "failed", "ok"]
    assert res.n_failed == 1 and "corrupt bag" in res.items[2].error
    assert res.items[1].figures == {"length": 3}
    assert len(seen) == 4 and seen[-1][1:] == (4, 4)
    assert (out / "summary.csv").is_file()
    lines = {r.getMessage().split(":")[0]: r.getMessage() for r in caplog.records}
    assert lines["run0"].startswith("run0: ok (") and lines["run0"].endswith(" s)")
    assert lines["run2"].startswith("run2: failed (") and lines["run2"].endswith("re-record it")
    again = run_batch(inputs, out, task=_task, workers=1, processes=False)
    assert [i.status for i in again.items] == ["skipped", "skipped", "failed", "skipped"]
    cfg = FurrowConfig()
    cfg.patches.travel_m = 0.5
    third = run_batch(inputs[:1], out, task=_task, config=cfg, workers=1, processes=False)
    assert third.items[0].status == "ok"  # a new config hash reprocesses the run


def test_local_cluster_leaves_port_8787_alone():
    """With 8787 held by another process, a local cluster starts without distributed's
    "Port 8787 is already in use" warning: its HTTP server never asks for that port."""
    holder = socket.socket()
    try:
        holder.bind(("", 8787))
        holder.listen(1)
    except OSError:  # held by someone else already: occupied all the same
        pass
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            cluster = local_cluster(1, processes=False)
            port = cluster.scheduler.http_server.port
            cluster.close()
    finally:
        holder.close()
    assert port != 8787
    assert not [w for w in caught if "8787" in str(w.message)], [str(w.message) for w in caught]


def test_worker_thread_pools_capped(tmp_path):
    """A task in a worker sees its share of the cores in OpenCV, OpenMP and BLAS alike (the
    far-range gradient boosting spun OpenMP threads against the other worker: 170 s, not 12)."""
    import cv2
    from threadpoolctl import threadpool_info

    from furrow.jobs.batch import _run_one

    seen = {}

    def task(inp, out_dir, config, model_dir):
        seen["cv"] = cv2.getNumThreads()
        seen["pools"] = {p["user_api"]: p["num_threads"] for p in threadpool_info()}
        return {}

    before = cv2.getNumThreads()
    item = _run_one(task, tmp_path / "in", tmp_path / "out", FurrowConfig(), None, cv_threads=1)
    assert item.status == "ok"
    assert seen["cv"] == 1
    assert seen["pools"] and all(n == 1 for n in seen["pools"].values()), seen["pools"]
    cv2.setNumThreads(before)
