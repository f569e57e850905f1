"""Atomic single-file writes and atomic output folders (failed or killed runs)."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from furrow.errors import WriterError
from furrow.io import atomic
from furrow.io.atomic import (
    HOSTNAME_ENV,
    atomic_output_dir,
    atomic_path,
    atomic_write_text,
    batch_attempt,
)


def _listing(folder: Path) -> dict[str, str]:
    return {p.name: p.read_text() for p in sorted(folder.iterdir()) if p.is_file()}


def test_atomic_write_replaces_and_leaves_no_temporary(tmp_path):
    target = tmp_path / "metrics.json"
    atomic_write_text(target, "old")
    atomic_write_text(target, "new")
    assert target.read_text() == "new"
    assert [p.name for p in tmp_path.iterdir()] == ["metrics.json"]


def test_atomic_path_keeps_the_old_file_on_error(tmp_path):
    target = tmp_path / "map.ply"
    target.write_text("earlier map")
    with pytest.raises(RuntimeError, match="writer crashed"):
        with atomic_path(target) as tmp:
            assert tmp.suffix == ".ply" and tmp.parent == tmp_path
            tmp.write_text("half a map")
            raise RuntimeError("writer crashed")
    assert target.read_text() == "earlier map"
    assert [p.name for p in tmp_path.iterdir()] == ["map.ply"]
    with pytest.raises(WriterError, match="did not produce a file"):
        with atomic_path(target):
            pass
    with pytest.raises(WriterError, match="does not exist; create it first"):
        atomic_write_text(tmp_path / "nope" / "x.txt", "x")


def test_output_dir_replaces_the_previous_output_whole(tmp_path):
    out = tmp_path / "runs" / "out"  # missing parents are created
    with atomic_output_dir(out) as tmp:
        assert tmp.parent == out.parent and tmp.is_dir() and not out.exists()
        (tmp / "a.txt").write_text("1")
        (tmp / "stale.txt").write_text("only in the first run")
    assert _listing(out) == {"a.txt": "1", "stale.txt": "only in the first run"}
    with atomic_output_dir(out) as tmp:
        (tmp / "a.txt").write_text("2")
    assert _listing(out) == {"a.txt": "2"}  # nothing of the earlier run is left
    assert [p.name for p in out.parent.iterdir()] == ["out"]


def test_failed_run_leaves_the_previous_output_intact(tmp_path):
    out = tmp_path / "out"
    with atomic_output_dir(out) as tmp:
        (tmp / "report.html").write_text("good run")
    with pytest.raises(ValueError, match="stage 3 failed"):
        with atomic_output_dir(out) as tmp:
            (tmp / "report.html").write_text("half")
            raise ValueError("stage 3 failed")
    assert _listing(out) == {"report.html": "good run"}
    assert [p.name for p in tmp_path.iterdir()] == ["out"]


def test_output_dir_refuses_a_file(tmp_path):
    f = tmp_path / "out"
    f.write_text("x")
    with pytest.raises(WriterError, match="exists and is not a folder"):
        with atomic_output_dir(f):
            pass


def test_killed_run_leaves_the_previous_output_intact(tmp_path):
    out = tmp_path / "out"
    with atomic_output_dir(out) as tmp:
        (tmp / "trajectory_tum.txt").write_text("previous result")
    script = textwrap.dedent(
        f"""
        import sys, time
        from furrow.io.atomic import atomic_output_dir
        with atomic_output_dir({str(out)!r}) as tmp:
            (tmp / "trajectory_tum.txt").write_text("partial")
            print("ready", flush=True)
            time.sleep(60)
        """
    )
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "ready"
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
    assert proc.returncode == -signal.SIGKILL
    assert _listing(out) == {"trajectory_tum.txt": "previous result"}
    leftovers = sorted(p.name for p in tmp_path.iterdir() if p.name != "out")
    assert len(leftovers) == 2 and leftovers[1].startswith(f".out.tmp-{proc.pid}.")
    assert leftovers[0] == ".out.lock"  # the dead writer's lock, taken over below
    # the next run cleans up after the killed one and replaces the output
    with atomic_output_dir(out) as tmp:
        (tmp / "trajectory_tum.txt").write_text("new result")
    assert _listing(out) == {"trajectory_tum.txt": "new result"}
    assert [p.name for p in tmp_path.iterdir()] == ["out"]


def test_a_run_killed_mid_swap_gets_its_previous_output_back(tmp_path):
    # the state after "out -> .out.old-PID-..." and before ".out.tmp-... -> out"
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    backup = tmp_path / f".out.old-{dead.pid}-0000abcd"
    backup.mkdir()
    (backup / "states.csv").write_text("previous")
    out = tmp_path / "out"
    with pytest.raises(KeyboardInterrupt):
        with atomic_output_dir(out) as tmp:
            assert _listing(out) == {"states.csv": "previous"}  # restored before the run
            (tmp / "states.csv").write_text("interrupted")
            raise KeyboardInterrupt
    assert _listing(out) == {"states.csv": "previous"}
    assert [p.name for p in tmp_path.iterdir()] == ["out"]


def test_a_live_writer_holds_the_folder_and_a_dead_ones_lock_is_taken_over(tmp_path):
    out = tmp_path / "out"
    lock = tmp_path / ".out.lock"
    live = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        lock.write_text(f"{live.pid}\n")
        with pytest.raises(WriterError, match=rf"another furrow process \(pid {live.pid}\)"):
            with atomic_output_dir(out):
                pass
        assert lock.read_text() == f"{live.pid}\n" and not out.exists()
    finally:
        live.kill()
        live.wait()
    with atomic_output_dir(out) as tmp:  # the holder is gone: its lock is stale
        held = json.loads(lock.read_text())
        assert held["pid"] == os.getpid() and held["host"] == socket.gethostname()
        assert held["start_ticks"] > 0 and held["batch"] is None
        (tmp / "a.txt").write_text("x")
    assert not lock.exists() and (out / "a.txt").read_text() == "x"


HOLDER = """
import contextlib, sys, time
from pathlib import Path
from furrow.errors import WriterError
from furrow.io import atomic

atomic.HEARTBEAT_S = 0.2
out, batch = Path(sys.argv[1]), sys.argv[2]
go = out.with_name("go")
try:
    with atomic.batch_attempt(batch) if batch else contextlib.nullcontext():
        with atomic.atomic_output_dir(out) as tmp:
            (tmp / "who.txt").write_text("holder")
            print("ready", flush=True)
            while not go.exists():
                time.sleep(0.05)
    print("done", flush=True)
except WriterError as err:
    print("error:", err, flush=True)
"""


def _holder(out: Path, *, host: str | None = None, batch: str = "") -> subprocess.Popen:
    """A writer in another process that holds ``out`` until a file ``go`` appears beside it."""
    env = dict(os.environ)
    if host:
        env[HOSTNAME_ENV] = host
    proc = subprocess.Popen(
        [sys.executable, "-c", HOLDER, str(out), batch], stdout=subprocess.PIPE, text=True, env=env
    )
    assert proc.stdout.readline().strip() == "ready"
    return proc


def _state(pid: int) -> str:
    stat = Path(f"/proc/{pid}/stat").read_text()
    return stat[stat.rindex(")") + 2]


def test_a_killed_writer_left_as_a_zombie_loses_its_lock(tmp_path):
    # kill(pid, 0) succeeds on a zombie: the lock must not take that for a live writer
    out = tmp_path / "out"
    proc = _holder(out)
    os.kill(proc.pid, signal.SIGKILL)
    deadline = time.monotonic() + 10
    while _state(proc.pid) != "Z" and time.monotonic() < deadline:
        time.sleep(0.02)
    try:
        assert _state(proc.pid) == "Z"  # killed, not reaped
        os.kill(proc.pid, 0)  # ... and still "exists"
        with atomic_output_dir(out) as tmp:
            (tmp / "who.txt").write_text("next run")
        assert _listing(out) == {"who.txt": "next run"}
        assert [p.name for p in tmp_path.iterdir()] == ["out"]  # its temporary folder gone
    finally:
        proc.wait(timeout=30)


def test_a_lock_naming_a_reused_pid_is_taken_over(tmp_path):
    out = tmp_path / "out"
    lock = tmp_path / ".out.lock"
    live = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:  # the pid lives, but it is a process started at another time than the lock's holder
        lock.write_text(
            json.dumps({"host": socket.gethostname(), "pid": live.pid, "start_ticks": 1,
                        "batch": None, "token": "0123"})
        )  # fmt: skip
        with atomic_output_dir(out) as tmp:
            (tmp / "a.txt").write_text("x")
        assert (out / "a.txt").read_text() == "x"
    finally:
        live.kill()
        live.wait()


def test_another_hosts_lock_is_judged_by_its_heartbeat_not_by_a_pid(tmp_path, monkeypatch):
    out = tmp_path / "out"
    lock = tmp_path / ".out.lock"
    monkeypatch.setenv(HOSTNAME_ENV, "host-b")
    holder = _holder(out, host="host-a")
    try:
        with pytest.raises(WriterError, match=r"another furrow process \(pid \d+ on host-a, "):
            with atomic_output_dir(out):
                pass
        # a live holder's heartbeat refreshes the lock: set back, it is fresh again at once
        stale = time.time() - atomic.STALE_AFTER_S - 30
        os.utime(lock, (stale, stale))
        deadline = time.monotonic() + 10
        while lock.stat().st_mtime == stale and time.monotonic() < deadline:
            time.sleep(0.05)
        with pytest.raises(WriterError, match="on host-a"):
            with atomic_output_dir(out):
                pass
    finally:
        holder.kill()
        holder.wait()
    # the holder is dead, and reaped: its pid names no process here, yet on another host a pid
    # says nothing, so the lock holds until its heartbeat is stale
    with pytest.raises(WriterError, match="on host-a"):
        with atomic_output_dir(out):
            pass
    stale = time.time() - atomic.STALE_AFTER_S - 1
    os.utime(lock, (stale, stale))
    with atomic_output_dir(out) as tmp:
        assert json.loads(lock.read_text())["host"] == "host-b"
        (tmp / "who.txt").write_text("host-b")
    assert _listing(out) == {"who.txt": "host-b"}
    assert [p.name for p in tmp_path.iterdir()] == ["out"]  # host-a's temporary folder gone


def test_a_retried_attempt_in_the_same_batch_takes_over_and_the_first_is_dropped(tmp_path):
    out = tmp_path / "out"
    first = _holder(out, batch="batch-1")  # alive: a worker the scheduler gave up for lost
    try:
        with pytest.raises(WriterError, match=rf"another furrow process \(pid {first.pid}\)"):
            with batch_attempt("batch-2"), atomic_output_dir(out):
                pass  # another batch does not take a live writer's folder
        with batch_attempt("batch-1"), atomic_output_dir(out) as tmp:
            (tmp / "who.txt").write_text("retry")
        assert _listing(out) == {"who.txt": "retry"}
        (tmp_path / "go").write_text("")
        line = first.stdout.readline().strip()
        assert line.startswith("error:") and "taken over" in line, line
    finally:
        (tmp_path / "go").write_text("")
        first.wait(timeout=30)
    assert _listing(out) == {"who.txt": "retry"}  # the first attempt's output never lands
    assert sorted(p.name for p in tmp_path.iterdir()) == ["go", "out"]


def test_an_os_error_while_filling_is_a_writer_error(tmp_path):
    out = tmp_path / "out"
    with pytest.raises(WriterError, match=r"out: cannot write the output \(No space left"):
        with atomic_output_dir(out):
            raise OSError(28, "No space left on device")
    assert not out.exists() and list(tmp_path.iterdir()) == []
