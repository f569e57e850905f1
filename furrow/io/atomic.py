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
naming the first (a lock file ``.<name>.lock`` holds the writer's pid while it works; a lock
left by a process that no longer exists is taken over). An OSError while the block fills the
folder (a full disk, a file size limit) becomes a WriterError naming the target.
"""

from __future__ import annotations

import logging
import os
import secrets
import shutil
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from furrow.errors import WriterError

__all__ = ["atomic_output_dir", "atomic_path", "atomic_write_bytes", "atomic_write_text"]

log = logging.getLogger(__name__)

_TMP = ".tmp-"
_OLD = ".old-"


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


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # exists, owned by someone else
        return True
    return True


def _siblings(target: Path, marker: str) -> list[Path]:
    prefix = f".{target.name}{marker}"
    return sorted(p for p in target.parent.glob(prefix + "*") if p.is_dir())


def _pid_of(path: Path, target: Path, marker: str) -> int | None:
    rest = path.name[len(f".{target.name}{marker}") :]
    pid = rest.split("-", 1)[0]
    return int(pid) if pid.isdigit() else None


def _recover(target: Path) -> None:
    """Undo what a killed earlier run left: restore a backup that never got replaced, remove
    temporary folders of dead processes and backups whose replacement is in place."""
    olds = _siblings(target, _OLD)
    if not target.exists() and olds:
        newest = max(olds, key=lambda p: p.stat().st_mtime)
        log.warning(
            "%s: restoring the previous output from %s (a run died mid-swap)", target, newest
        )
        os.replace(newest, target)
        olds.remove(newest)
    for old in olds:
        pid = _pid_of(old, target, _OLD)
        if pid is None or not _pid_alive(pid) or pid == os.getpid():
            shutil.rmtree(old, ignore_errors=True)
    for tmp in _siblings(target, _TMP):
        pid = _pid_of(tmp, target, _TMP)
        if pid is not None and not _pid_alive(pid):
            log.info("%s: removing %s left by a run that was killed", target, tmp.name)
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
    lock = _lock(target)
    try:
        _recover(target)
        token = f"{os.getpid()}-{secrets.token_hex(4)}"
        tmp = target.with_name(f".{target.name}{_TMP}{token}")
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
    finally:
        lock.unlink(missing_ok=True)


def _lock(target: Path) -> Path:
    """Take ``.<name>.lock`` beside ``target`` for this process (its pid inside).

    Raises:
        WriterError: a live process holds it, or it cannot be created.
    """
    lock = target.with_name(f".{target.name}.lock")
    for _ in range(2):
        try:
            fd = os.open(lock, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
        except FileExistsError:
            try:
                pid = int(lock.read_text().strip() or 0)
            except (OSError, ValueError):
                pid = 0
            if pid and pid != os.getpid() and _pid_alive(pid):
                raise WriterError(
                    f"{target}: another furrow process (pid {pid}) is writing this folder; "
                    "wait for it to finish or give another --out"
                ) from None
            lock.unlink(missing_ok=True)  # stale: its process is gone
            continue
        except OSError as err:
            raise WriterError(f"{target}: cannot create the output folder ({err})") from err
        with os.fdopen(fd, "w") as fh:
            fh.write(f"{os.getpid()}\n")
        return lock
    raise WriterError(f"{target}: cannot take the lock {lock.name}; remove it if no run is active")
