"""Many runs at once on dask.distributed: one task per run, failures isolated, resumable.

Each run is processed by a *task* (by default :func:`furrow.jobs.run.run_pipeline` through
:func:`process_run`) into ``OUT/<run name>/``. A run whose ``metrics.json`` records the same
config hash and input checksum is skipped. The batch writes ``summary.csv`` and ``summary.md``.
"""

from __future__ import annotations

import json
import logging
import os
import secrets
import time
from collections.abc import Callable, Sequence
from contextlib import nullcontext
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import pandas as pd

from furrow.config import FurrowConfig, config_hash
from furrow.errors import FurrowError
from furrow.io import input_checksum
from furrow.io.atomic import batch_attempt
from furrow.io.markdown import to_markdown

__all__ = [
    "BatchItem",
    "BatchResult",
    "input_checksum",
    "local_cluster",
    "run_batch",
    "run_name_for",
    "run_names_for",
]

log = logging.getLogger(__name__)

Task = Callable[[Path, Path, FurrowConfig, Path | None], dict[str, Any]]
"""task(input_path, out_dir, config, model_dir) -> key figures; writes out_dir/metrics.json."""


@dataclass
class BatchItem:
    """The outcome of one run in a batch."""

    run: str
    input: str
    out_dir: str
    status: str  # "ok", "failed" or "skipped"
    duration_s: float = 0.0
    error: str = ""
    figures: dict[str, Any] = field(default_factory=dict)


@dataclass
class BatchResult:
    """All outcomes of a batch, in input order."""

    items: list[BatchItem]
    summary_csv: Path | None = None

    @property
    def n_failed(self) -> int:
        return sum(i.status == "failed" for i in self.items)

    def table(self) -> pd.DataFrame:
        """One row per run: run, status, duration, error and the key figures."""
        rows = []
        for it in self.items:
            row = {k: v for k, v in asdict(it).items() if k != "figures"}
            row.update(it.figures)
            rows.append(row)
        return pd.DataFrame(rows)


def run_name_for(path: Path) -> str:
    """Output folder name of an input: its file or folder name without a bag suffix."""
    return path.stem if path.suffix in (".bag", ".mcap", ".db3") else path.name


def run_names_for(paths: Sequence[Path]) -> list[str]:
    """Output folder names of the inputs, in order: :func:`run_name_for` where that is
    unique; inputs that share it (``sims/a/run.mcap``, ``sims/b/run.mcap``) are named by the
    shortest suffix of their parent folders that tells them apart (``a``, ``b``; ``x-a`` and
    ``y-a`` for ``x/a/run.mcap`` and ``y/a/run.mcap``), or that suffix and the base name when
    the folders alone would clash with another input's name.

    Raises:
        FurrowError: the same input is given twice, or two inputs in one folder share a name
            (``x/a.bag`` and ``x/a.mcap``: no folder tells them apart).
    """
    resolved = [p.resolve() for p in paths]
    seen: dict[Path, Path] = {}
    for p, r in zip(paths, resolved, strict=True):
        if r in seen:
            raise FurrowError(f"batch: {p} is given twice (as {seen[r]} and {p}); give it once")
        seen[r] = p
    names = [run_name_for(p) for p in paths]
    groups: dict[str, list[int]] = {}
    for i, n in enumerate(names):
        groups.setdefault(n, []).append(i)
    taken = {n for n, idx in groups.items() if len(idx) == 1}
    for base, idx in groups.items():
        if len(idx) == 1:
            continue
        # the folders below the filesystem root (its anchor "/" is no name)
        parents = [resolved[i].parent.parts[1:] for i in idx]
        for k in range(1, max(len(q) for q in parents) + 1):
            cand = ["-".join(q[-k:]) for q in parents]
            if len(set(cand)) == len(cand):
                break
        else:
            raise FurrowError(
                f"batch: {', '.join(str(paths[i]) for i in idx)} share the run name {base!r} "
                "in one folder; rename one of them"
            )
        if taken & set(cand):
            cand = [f"{c}-{base}" for c in cand]
        for i, c in zip(idx, cand, strict=True):
            names[i] = c
        taken |= set(cand)
    return names


def _is_done(out_dir: Path, cfg_hash: str, checksum: str) -> bool:
    metrics = out_dir / "metrics.json"
    if not metrics.is_file():
        return False
    try:
        m = json.loads(metrics.read_text())
    except (OSError, ValueError):
        return False
    return m.get("config_hash") == cfg_hash and m.get("input_checksum") == checksum


def _run_one(
    task: Task,
    inp: Path,
    out_dir: Path,
    config: FurrowConfig,
    model_dir: Path | None,
    cv_threads: int | None = None,
    batch_id: str | None = None,
) -> BatchItem:
    """Run one task; any error becomes a failed item with a one-line message.

    ``cv_threads`` caps OpenCV's thread pool and the OpenMP and BLAS pools (threadpoolctl) in
    this worker: a local cluster splits the cores between its workers instead of letting each
    worker's libraries take them all (the far-range gradient-boosting fit took 170 s with
    OpenMP spinning against the other worker, 12 s with one thread). ``batch_id``
    marks the task's output folder as this batch's: when the scheduler retries the task after
    losing its worker, the retry takes over the lost attempt's lock (furrow.io.atomic)."""
    t0 = time.perf_counter()
    limits: Any = nullcontext()
    if cv_threads is not None:
        import cv2
        from threadpoolctl import threadpool_limits

        cv2.setNumThreads(cv_threads)
        limits = threadpool_limits(limits=cv_threads)  # OpenMP (gradient boosting) and BLAS
    try:
        with limits, batch_attempt(batch_id):
            figures = task(inp, out_dir, config, model_dir) or {}
        return BatchItem(
            inp.name, str(inp), str(out_dir), "ok", time.perf_counter() - t0, figures=figures
        )
    except FurrowError as err:
        msg = str(err).splitlines()[0] if str(err) else type(err).__name__
    except Exception as err:  # a bug in one run must not stop the others
        msg = f"{type(err).__name__}: {str(err).splitlines()[0] if str(err) else ''}"
    return BatchItem(
        inp.name, str(inp), str(out_dir), "failed", time.perf_counter() - t0, error=msg
    )


def _cores_per_worker(client: Any) -> int | None:
    """The cores of each worker's machine shared out among the workers on it (the smallest
    share over the machines), or None when the cluster cannot tell."""
    try:
        cores = client.run(os.cpu_count)  # {worker address: cores of its machine}
        hosts: dict[str, list[int]] = {}
        for addr, n in cores.items():
            hosts.setdefault(addr.rsplit(":", 1)[0], []).append(int(n or 1))
        return max(1, min(v[0] // len(v) for v in hosts.values()))
    except Exception:  # an old or locked-down cluster: leave the workers' OpenCV alone
        return None


def process_run(
    inp: Path, out_dir: Path, config: FurrowConfig, model_dir: Path | None
) -> dict[str, Any]:
    """The default task: the main job (``furrow run``) on one input."""
    from furrow.jobs.run import run_pipeline

    result = run_pipeline(inp, out_dir, config=config, model_dir=model_dir)
    return result.key_figures()


def local_cluster(workers: int = 2, processes: bool = True):
    """A dask LocalCluster of ``workers`` single-threaded workers, without the dashboard.

    The scheduler's HTTP server (health and metrics routes) starts whatever the dashboard
    setting: with ``dashboard_address=None`` distributed still binds it to port 8787 and warns
    "Port 8787 is already in use" when another process holds that port. It is bound here to a
    free port on the loopback interface, with the dashboard off (``dashboard=False``).

    Dask's nanny starts worker processes with ``MALLOC_TRIM_THRESHOLD_=65536``, which also pins
    glibc's mmap threshold at 128 kB: every larger numpy temporary is then mmapped and faulted
    in afresh. A simulated run took 14.2 s in such a worker against 8.8 s in a plain process
    (10 s of system time, 5.2 M page faults against 57 k); the workers here keep glibc's
    defaults (7.0 s).

    The workers log only what is critical (``silence_logs``): when the cluster closes, a worker
    whose heartbeat meets the scheduler already gone logs "ERROR - Failed to communicate with
    scheduler during heartbeat" with a traceback (seen on `make demo`), and a run's own errors
    come back through its task's result, one line each, not through the workers' logs."""
    import dask
    from dask.distributed import LocalCluster

    with dask.config.set({"distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": None}):
        return LocalCluster(
            n_workers=workers,
            threads_per_worker=1,
            processes=processes,
            dashboard_address="127.0.0.1:0",
            scheduler_kwargs={"dashboard": False},
            silence_logs=logging.CRITICAL,
        )


def run_batch(
    inputs: Sequence[str | Path],
    out_root: str | Path,
    *,
    config: FurrowConfig | None = None,
    model_dir: str | Path | None = None,
    workers: int | None = None,
    scheduler: str | None = None,
    task: Task | None = None,
    processes: bool = True,
    on_progress: Callable[[BatchItem, int, int], None] | None = None,
) -> BatchResult:
    """Process every input as one dask task and write ``summary.csv`` / ``summary.md``.

    ``scheduler`` is the address of an existing cluster; otherwise a LocalCluster with
    ``workers`` single-threaded worker processes (default 2) is started and closed.
    Runs already finished with the same config hash and input checksum are skipped.
    A failing run is reported with its one-line error; the others finish.

    Raises:
        FurrowError: no inputs, an input given twice, or no cluster.
    """
    from dask.distributed import Client, as_completed

    cfg = config or FurrowConfig()
    task = task or process_run
    out = Path(out_root)
    paths = [Path(p) for p in inputs]
    if not paths:
        raise FurrowError("batch: no inputs given; pass one or more run paths")
    names = run_names_for(paths)
    for p, name in zip(paths, names, strict=True):
        if name != run_name_for(p):
            log.info("%s: run name %r (inputs share the name %r)", p, name, run_name_for(p))
    out.mkdir(parents=True, exist_ok=True)
    mdir = Path(model_dir) if model_dir else None
    cfg_hash = config_hash(cfg)

    items: dict[int, BatchItem] = {}
    todo = []
    for i, (p, name) in enumerate(zip(paths, names, strict=True)):
        od = out / name
        if p.exists() and _is_done(od, cfg_hash, input_checksum(p)):
            items[i] = BatchItem(name, str(p), str(od), "skipped", figures=_figures(od))
            if on_progress:
                on_progress(items[i], len(items), len(paths))
        else:
            todo.append(i)

    if todo:
        cluster = None
        try:
            if scheduler:
                client = Client(scheduler, timeout="10s")
            else:
                cluster = local_cluster(workers or 2, processes)
                client = Client(cluster)
        except (OSError, TimeoutError) as err:
            raise FurrowError(
                f"batch: cannot reach the dask scheduler {scheduler!r} ({err})"
            ) from None
        try:
            cv_threads = _cores_per_worker(client)
            batch_id = secrets.token_hex(8)  # this batch's attempts, whichever worker runs them
            futures = {
                client.submit(
                    _run_one,
                    task,
                    paths[i],
                    out / names[i],
                    cfg,
                    mdir,
                    cv_threads,
                    batch_id,
                    pure=False,
                ): i
                for i in todo
            }
            for fut in as_completed(futures):
                i = futures[fut]
                item = fut.result()
                item.run = names[i]
                items[i] = item
                log.info(
                    "%s: %s (%.1f s)%s",
                    item.run,
                    item.status,
                    item.duration_s,
                    f" {item.error}" if item.error else "",
                )
                if on_progress:
                    on_progress(item, len(items), len(paths))
        finally:
            client.close()
            if cluster is not None:
                cluster.close()

    result = BatchResult([items[i] for i in range(len(paths))])
    table = result.table()
    result.summary_csv = out / "summary.csv"
    tmp = out / "summary.csv.tmp"
    table.to_csv(tmp, index=False)
    tmp.replace(result.summary_csv)
    (out / "summary.md").write_text(to_markdown(table))
    return result


def _figures(out_dir: Path) -> dict[str, Any]:
    try:
        return json.loads((out_dir / "metrics.json").read_text()).get("key_figures", {})
    except (OSError, ValueError):
        return {}
