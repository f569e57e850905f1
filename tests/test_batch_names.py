"""Run names of batch inputs: the file or folder name, or, where inputs share it (the
simulator's ``DIR/run.mcap``), the shortest distinct suffix of their parent folders."""

from __future__ import annotations

from pathlib import Path

import pandas as pd
import pytest
from test_batch_unit import _task

from furrow.errors import FurrowError
from furrow.jobs.batch import run_batch, run_names_for


def test_unique_names_stay():
    assert run_names_for([Path("a/x.bag"), Path("b/y.mcap"), Path("kitti_seq")]) == [
        "x",
        "y",
        "kitti_seq",
    ]


def test_shared_names_take_their_parent_folders(tmp_path):
    paths = [tmp_path / "sims" / s / "run.mcap" for s in ("mixed-1", "mixed-2", "olive")]
    assert run_names_for(paths) == ["mixed-1", "mixed-2", "olive"]
    deep = [tmp_path / x / "a" / "run.mcap" for x in ("x", "y")]
    assert run_names_for(deep) == ["x-a", "y-a"]
    clash = [tmp_path / "p" / "run.mcap", tmp_path / "q" / "run.mcap", tmp_path / "p.bag"]
    assert run_names_for(clash) == ["p-run", "q-run", "p"]


def test_the_same_input_twice_is_an_error(tmp_path):
    p = tmp_path / "a" / "run.mcap"
    with pytest.raises(FurrowError, match=r"is given twice"):
        run_names_for([p, tmp_path / "a" / ".." / "a" / "run.mcap"])


def test_batch_over_sim_layout_names_runs_by_folder(tmp_path):
    inputs = []
    for name in ("ploughed-0", "ploughed-1", "gravel-0"):
        p = tmp_path / "sims" / name / "run.mcap"
        p.parent.mkdir(parents=True)
        p.write_text(name)
        inputs.append(p)
    out = tmp_path / "out"
    res = run_batch(inputs, out, task=_task, workers=1, processes=False)
    assert [i.run for i in res.items] == ["ploughed-0", "ploughed-1", "gravel-0"]
    assert all(i.status == "ok" for i in res.items)
    assert sorted(p.name for p in out.iterdir() if p.is_dir()) == sorted(i.run for i in res.items)
    summary = pd.read_csv(out / "summary.csv")
    assert summary["input"].tolist() == [str(p) for p in inputs]


def test_names_never_take_the_filesystem_root_and_same_folder_clashes_fail():
    """``/data/run.mcap`` and ``/mnt/data/run.mcap``: names below the root ("/-data" would
    write into the root); two inputs in one folder that share a stem cannot be told apart."""
    assert run_names_for([Path("/data/run.mcap"), Path("/mnt/data/run.mcap")]) == [
        "data",
        "mnt-data",
    ]
    with pytest.raises(FurrowError, match=r"share the run name 'a' in one folder"):
        run_names_for([Path("/tmp/x/a.bag"), Path("/tmp/x/a.mcap")])
