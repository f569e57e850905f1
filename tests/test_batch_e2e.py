"""`furrow batch` end to end on a dask LocalCluster: four simulated runs and a corrupt bag.

The four succeed with outputs equal to `furrow run` on each alone, the corrupt one is reported
with its one-line error and makes the exit code 1, and a second invocation skips the four.
The runs are full single-terrain routes without images (tests/simruns.py), about 4 s each.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import pandas as pd
import pytest
import simruns

from furrow.jobs.run import run_pipeline

pytestmark = pytest.mark.slow


@pytest.fixture(scope="session")
def sims(tmp_path_factory) -> dict[str, Path]:
    return simruns.proprio_sims(tmp_path_factory)


@pytest.fixture()
def batch_inputs(sims, tmp_path) -> list[Path]:
    four = [sims[f"{t}-0"] for t in simruns.TERRAINS]
    bag = (four[0] / "run.mcap").read_bytes()
    corrupt = tmp_path / "corrupt.mcap"  # a bag cut off in the middle, as by a full disk
    corrupt.write_bytes(bag[: len(bag) // 2])
    return [*four, corrupt]


def _files(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir()) if p.is_file()}


def _comparable(name: str, data: bytes) -> object:
    """metrics.json without the stage timings (wall clock); every other file byte for byte."""
    if name == "metrics.json":
        m = json.loads(data)
        m.pop("timing_s")
        return m
    return hashlib.sha256(data).hexdigest()


def test_batch_four_runs_and_a_corrupt_bag(batch_inputs, tmp_path):
    *four, corrupt = batch_inputs
    single = tmp_path / "single"
    for inp in four:
        run_pipeline(inp, single / inp.name)

    out = tmp_path / "batch"
    args = ["batch", *map(str, batch_inputs), "--out", str(out), "--workers", "2"]
    proc = simruns.furrow_cli(*args)
    assert proc.returncode == 1, proc.stderr[-3000:]
    assert "1 of 5 runs failed" in proc.stderr
    lines = {ln.split(":")[0]: ln for ln in proc.stdout.splitlines() if ": " in ln}
    for inp in four:
        assert lines[inp.name].startswith(f"{inp.name}: ok")
    assert lines["corrupt"].startswith("corrupt: failed") and "corrupt.mcap" in lines["corrupt"]

    summary = pd.read_csv(out / "summary.csv")
    assert summary["run"].tolist() == [p.name for p in four] + ["corrupt"]
    assert summary["status"].tolist() == ["ok"] * 4 + ["failed"]
    failed = summary.set_index("run").loc["corrupt"]
    assert "\n" not in failed["error"] and "corrupt.mcap" in failed["error"]
    assert summary.loc[:3, "travel_reduction"].notna().all()
    assert not (out / "corrupt").exists()

    for inp in four:
        a, b = _files(single / inp.name), _files(out / inp.name)
        assert sorted(a) == sorted(b)
        for name in a:
            assert _comparable(name, a[name]) == _comparable(name, b[name]), (inp.name, name)

    # again: the four are skipped (same config hash and input checksum), the corrupt one fails
    before = {p.name: _files(out / p.name) for p in four}
    again = simruns.furrow_cli(*args)
    assert again.returncode == 1
    for inp in four:
        assert f"{inp.name}: skipped" in again.stdout
    assert "corrupt: failed" in again.stdout
    assert {p.name: _files(out / p.name) for p in four} == before
    summary2 = pd.read_csv(out / "summary.csv")
    assert summary2["status"].tolist() == ["skipped"] * 4 + ["failed"]
    assert (
        summary2.loc[:3, "travel_reduction"].tolist()
        == summary.loc[:3, "travel_reduction"].tolist()
    )
