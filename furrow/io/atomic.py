"""Atomic writes: single files and whole output folders.

A single file is written to a temporary sibling in the same folder, flushed to disk and moved
over the target with :func:`os.replace`, so a reader sees either the old file or the new one.

A whole output folder is built in a temporary sibling folder (``.<name>.tmp-<pid>-<random>``)
and moved into place only when the block that fills it finishes without an exception:

    with atomic_output_dir(out_dir) as tmp:
        (tmp / "metrics.json").write_text(...)
        ...                       # an exception or a kill here leaves ``out_dir`` untouched

A failed run (exception) removes its temporary folder. A killed run (SIGKILL, power loss)
leaves it behind; the next :func:`atomic_output_dir` on the same target removes temporary
folders of processes that no longer exist. An existing output folder is replaced by two
renames (old -> ``.<name>.old-...``, new -> ``<name>``) and then deleted; if the process dies
between the two renames, the next call puts the old folder back before it starts.

Two processes writing the same target at the same time: the second stops with a WriterError
naming the first. A lock file ``.<name>.lock`` names its holder fully (host, pid, the process's
start time, and the batch it works for, if any) and its mtime is refreshed every
``HEARTBEAT_S`` seconds while the holder works. A lock is taken over when its holder is gone:

- a retried attempt of the same run in the same batch (:func:`batch_attempt`) takes it over at
  once: the scheduler retries a task only when it has given its first worker up for lost, and
  a killed worker may linger as a zombie or sit on another host, where no pid can be asked;
- a holder on this host is gone when its pid no longer exists, is a zombie, or belongs to a
  process started at another time (the pid was reused);
- a holder on another host (a cluster whose workers share the output folder over NFS) is
  judged by its heartbeat alone, never by a local pid: stale after ``STALE_AFTER_S`` seconds.

Why a lock with takeover rather than no lock for batch attempts: a single ``furrow run`` must
still refuse a folder that a live process is writing, and one mechanism serves both. The atomic
rename still decides between two attempts that both believe they hold the folder: an attempt
whose lock was taken over finds so before its swap and gives up with a WriterError, and the
temporary folders of writers that no longer hold the lock are removed by the one that does.

An OSError while the block fills the folder (a full disk, a file size limit) becomes a
WriterError naming the target.
"""

from __future__ import annotations

import contextvars
import hashlib
import json
import logging
import os
import secrets
import shutil
import socket
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import asdict, dataclass
from pathlib import Path

from furrow.errors import WriterError

__all__ = [
    "HEARTBEAT_S",
    "STALE_AFTER_S",
    "atomic_output_dir",
    "atomic_path",
    "atomic_write_bytes",
    "atomic_write_text",
    "batch_attempt",
]

log = logging.getLogger(__name__)

_TMP = ".tmp-"
_OLD = ".old-"

HEARTBEAT_S = 5.0
"""How often a lock's holder refreshes the lock file's mtime, in seconds."""
STALE_AFTER_S = 120.0
"""A lock from another host whose mtime is older than this (seconds) has lost its holder. The
hosts' clocks must agree to well within this; a long call that holds the GIL delays the
heartbeat, and none in furrow comes near it."""

HOSTNAME_ENV = "FURROW_TEST_HOSTNAME"
"""Tests only: pretend to be another host, to test two hosts sharing a folder on one machine."""

_batch: contextvars.ContextVar[str | None] = contextvars.ContextVar("furrow_batch", default=None)


def _fsync_dir(path: Path) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:  # pragma: no cover - platforms without directory fds
        return
    try:
        os.fsync(fd)
    except OSError:  # pragma: no cover
        pass
    finally:
        os.close(fd)


def _fsync_file(path: Path) -> None:
    with open(path, "rb") as fh:
        os.fsync(fh.fileno())


def _check_parent(path: Path) -> None:
    if not path.parent.is_dir():
        raise WriterError(f"{path}: the folder {path.parent} does not exist; create it first")
    if path.is_dir():
        raise WriterError(f"{path}: is a folder; give a file name")


@contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """Yield a temporary path next to ``path`` for a writer that wants a file name (open3d,
    matplotlib); when the block ends without an exception, move it over ``path``.

    The temporary name keeps ``path``'s suffix, so writers that pick the format from the
    extension (``.ply``, ``.png``) still work. On an exception the temporary file is removed
    and ``path`` is left as it was.

    Raises:
        WriterError: the parent folder does not exist, ``path`` is a folder, or the block
            finished without creating the temporary file.
    """
    target = Path(path)
    _check_parent(target)
    tmp = target.with_name(f".{target.stem}{_TMP}{os.getpid()}-{secrets.token_hex(4)}")
    tmp = tmp.with_name(tmp.name + target.suffix)
    try:
        yield tmp
        if not tmp.is_file():
            raise WriterError(f"{target}: the writer did not produce a file; nothing was written")
        _fsync_file(tmp)
        os.replace(tmp, target)
        _fsync_dir(target.parent)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def atomic_write_bytes(path: str | Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically (temporary sibling, fsync, rename); return the path.

    Raises:
        WriterError: the parent folder does not exist or ``path`` is a folder.
    """
    target = Path(path)
    with atomic_path(target) as tmp:
        with open(tmp, "wb") as fh:
            fh.write(data)
    return target


def atomic_write_text(path: str | Path, text: str, encoding: str = "utf-8") -> Path:
    """Write ``text`` to ``path`` atomically (see :func:`atomic_write_bytes`); return the path."""
    return atomic_write_bytes(path, text.encode(encoding))


@contextmanager
def batch_attempt(batch_id: str | None) -> Iterator[None]:
    """Mark the output folders written inside this block as attempts of one batch's runs: a
    retried attempt of a run (its first worker lost) then takes over the first one's lock.
    ``None``: no batch (a single run's lock)."""
    token = _batch.set(batch_id)
    try:
        yield
    finally:
        _batch.reset(token)


def _hostname() -> str:
    return os.environ.get(HOSTNAME_ENV) or socket.gethostname()


def _proc_stat(pid: int) -> tuple[str, int] | None:
    """(state, start time in clock ticks since boot) of a local process, or None when there is
    no such process or no /proc to ask."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    fields = stat[stat.rindex(")") + 2 :].split()  # after "pid (comm) "
    return fields[0], int(fields[19])


def _start_ticks(pid: int) -> int | None:
    st = _proc_stat(pid)
    return st[1] if st else None


def _pid_alive(pid: int, start_ticks: int | None = None) -> bool:
    """Whether a local process ``pid`` is alive: it exists, is no zombie (a killed child that
    nobody reaped still answers ``kill(pid, 0)``) and, when ``start_ticks`` is given, started
    at that time (else the pid was reused)."""
    st = _proc_stat(pid)
    if st is not None:
        state, ticks = st
        if state in ("Z", "X"):
            return False
        return start_ticks is None or ticks == start_ticks
    if Path("/proc/self/stat").exists():
        return False  # /proc answers for this host: no such process
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # exists, owned by someone else
        return True
    return True


@dataclass(frozen=True)
class _Holder:
    """Who holds an output folder's lock."""

    host: str
    pid: int
    start_ticks: int | None = None
    batch: str | None = None
    token: str = ""

    @classmethod
    def me(cls) -> _Holder:
        pid = os.getpid()
        return cls(_hostname(), pid, _start_ticks(pid), _batch.get(), secrets.token_hex(8))

    @classmethod
    def parse(cls, text: str) -> _Holder | None:
        """The holder written in a lock file; a bare pid (older furrow) is a holder on this
        host; None for an unreadable lock."""
        text = text.strip()
        if text.isdigit():
            return cls(_hostname(), int(text))
        try:
            d = json.loads(text)
            return cls(
                str(d["host"]), int(d["pid"]), d.get("start_ticks"), d.get("batch"), d["token"]
            )
        except (ValueError, KeyError, TypeError):
            return None

    def text(self) -> str:
        return json.dumps(asdict(self)) + "\n"

    def describe(self) -> str:
        return f"pid {self.pid}" if self.host == _hostname() else f"pid {self.pid} on {self.host}"


def _host_tag(host: str) -> str:
    return hashlib.sha1(host.encode()).hexdigest()[:8]


def _siblings(target: Path, marker: str) -> list[Path]:
    prefix = f".{target.name}{marker}"
    return sorted(p for p in target.parent.glob(prefix + "*") if p.is_dir())


def _recover(target: Path, own: Path) -> None:
    """Undo what an earlier writer left, with the lock held: restore a backup that never got
    replaced, then remove every other temporary folder and backup. Their writers no longer
    hold the lock (dead, or taken over), so nothing they left can still be swapped in."""
    olds = _siblings(target, _OLD)
    if not target.exists() and olds:
        newest = max(olds, key=lambda p: p.stat().st_mtime)
        log.warning(
            "%s: restoring the previous output from %s (a run died mid-swap)", target, newest
        )
        os.replace(newest, target)
        olds.remove(newest)
    for old in olds:
        shutil.rmtree(old, ignore_errors=True)
    for tmp in _siblings(target, _TMP):
        if tmp != own:
            log.info("%s: removing %s left by a writer that is gone", target, tmp.name)
            shutil.rmtree(tmp, ignore_errors=True)


def _swap_in(tmp: Path, target: Path, token: str) -> Path | None:
    """Move ``tmp`` to ``target``; an existing ``target`` goes to a backup that is returned."""
    old = None
    try:
        if target.exists():
            old = target.with_name(f".{target.name}{_OLD}{token}")
            os.replace(target, old)
        os.replace(tmp, target)
    except OSError as err:
        if old is not None and not target.exists():
            os.replace(old, target)
        raise WriterError(f"{target}: cannot move the new output into place ({err})") from err
    _fsync_dir(target.parent)
    return old


@contextmanager
def atomic_output_dir(path: str | Path, *, durable: bool = True) -> Iterator[Path]:
    """Yield an empty temporary folder beside ``path``; when the block ends without an
    exception, move it to ``path`` (replacing an earlier output folder there).

    On an exception the temporary folder is deleted and an earlier ``path`` is untouched.
    Missing parent folders of ``path`` are created. With ``durable`` every file is fsynced
    before the swap, so a power loss cannot leave a renamed folder of empty files.

    Raises:
        WriterError: ``path`` exists and is not a folder, or the folder cannot be created.
    """
    target = Path(path).absolute()
    if target.exists() and not target.is_dir():
        raise WriterError(f"{target}: exists and is not a folder; give a folder path for --out")
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise WriterError(f"{target.parent}: cannot create the output folder ({err})") from err
    with _Lock(target) as lock:
        token = f"{os.getpid()}.{_host_tag(lock.holder.host)}-{secrets.token_hex(4)}"
        tmp = target.with_name(f".{target.name}{_TMP}{token}")
        _recover(target, tmp)
        try:
            tmp.mkdir()
        except OSError as err:
            raise WriterError(f"{tmp}: cannot create a temporary output folder ({err})") from err
        try:
            yield tmp
            if durable:
                for f in tmp.rglob("*"):
                    if f.is_file():
                        _fsync_file(f)
                _fsync_dir(tmp)
            lock.check()
            old = _swap_in(tmp, target, token)
        except OSError as err:
            shutil.rmtree(tmp, ignore_errors=True)
            raise WriterError(
                f"{target}: cannot write the output ({err.strerror or err}); the earlier "
                "output, if any, is unchanged: free space or fix the folder and run again"
            ) from err
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)


class _Lock:
    """``.<name>.lock`` beside ``target``, held by this process while the block runs, its
    mtime refreshed every ``HEARTBEAT_S`` seconds by a daemon thread.

    Raises (on entry):
        WriterError: a live holder has it, or it cannot be created.
    """

    def __init__(self, target: Path) -> None:
        self.target = target
        self.path = target.with_name(f".{target.name}.lock")
        self.holder = _Holder.me()
        self._stop = threading.Event()
        self._beat: threading.Thread | None = None

    def __enter__(self) -> _Lock:
        for _ in range(3):
            try:
                fd = os.open(self.path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
            except FileExistsError:
                self._judge()  # raises while a live holder has it
                self.path.unlink(missing_ok=True)
                continue
            except OSError as err:
                raise WriterError(
                    f"{self.target}: cannot create the output folder ({err})"
                ) from err
            with os.fdopen(fd, "w") as fh:
                fh.write(self.holder.text())
            self._beat = threading.Thread(target=self._heartbeat, daemon=True)
            self._beat.start()
            return self
        raise WriterError(
            f"{self.target}: cannot take the lock {self.path.name}; remove it if no run is active"
        )

    def __exit__(self, *exc) -> None:
        self._stop.set()
        if self._beat is not None:
            self._beat.join()
        if self._ours():  # a writer that took it over keeps it
            self.path.unlink(missing_ok=True)

    def _read(self) -> tuple[_Holder | None, float | None]:
        try:
            text, mtime = self.path.read_text(), self.path.stat().st_mtime
        except OSError:
            return None, None
        return _Holder.parse(text), mtime

    def _ours(self) -> bool:
        holder, _ = self._read()
        return holder is not None and holder.token == self.holder.token

    def _judge(self) -> None:
        """Return when the existing lock may be taken over; raise while its holder lives."""
        held, mtime = self._read()
        me = self.holder
        if held is None or mtime is None:
            return  # unreadable or just released
        if held.batch is not None and held.batch == me.batch:
            log.warning(
                "%s: taking over the lock of an earlier attempt of this run (%s) in the same "
                "batch; its worker was given up for lost",
                self.target,
                held.describe(),
            )
            return
        if held.host != me.host:
            age = time.time() - mtime
            if age > STALE_AFTER_S:
                log.warning(
                    "%s: taking over a lock whose holder (%s) stopped its heartbeat %.0f s ago",
                    self.target,
                    held.describe(),
                    age,
                )
                return
            raise WriterError(
                f"{self.target}: another furrow process ({held.describe()}, heartbeat {age:.0f} s "
                "ago) is writing this folder; wait for it to finish or give another --out"
            )
        if held.pid != me.pid and _pid_alive(held.pid, held.start_ticks):
            raise WriterError(
                f"{self.target}: another furrow process (pid {held.pid}) is writing this "
                "folder; wait for it to finish or give another --out"
            )

    def _heartbeat(self) -> None:
        while not self._stop.wait(HEARTBEAT_S):
            if not self._ours():
                return
            try:
                os.utime(self.path)
            except OSError:
                return

    def check(self) -> None:
        """Raise if another writer has taken this lock over meanwhile (then the new holder's
        output wins and this one is dropped)."""
        if not self._ours():
            held, _ = self._read()
            who = held.describe() if held else "another writer"
            raise WriterError(
                f"{self.target}: the folder was taken over by {who} while this run worked "
                "(its worker was given up for lost); this attempt's output is dropped"
            )
