"""Atomic file writes: a file or a whole directory replaced in one step.

Everything the library writes to disk goes through these helpers: a file is written beside its
destination, flushed and fsynced, then renamed over it, so a crash leaves the old file or the new
one, never half of either. Directories are built under a temporary name and renamed into place.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path

__all__ = [
    "atomic_directory",
    "atomic_write_bytes",
    "atomic_write_text",
    "fsync_dir",
    "recover_directory",
]


def fsync_dir(path: Path) -> None:
    """fsync a directory so a rename inside it is durable."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically (temp file in the same directory, fsync, rename)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise
    fsync_dir(path.parent)


def atomic_write_text(path: Path, text: str) -> None:
    atomic_write_bytes(path, text.encode("utf-8"))


@contextlib.contextmanager
def atomic_directory(dest: Path, overwrite: bool = True) -> Iterator[Path]:
    """Build a directory under a temporary name; on success swap it in for ``dest``.

    Yields the temporary directory to write into. Files written inside should be fsynced by the
    caller (``atomic_write_bytes`` does it; this helper fsyncs every file once more before the
    rename). On an exception the temporary directory is removed and ``dest`` is untouched.

    On Linux the swap is one ``renameat2(RENAME_EXCHANGE)``: ``dest`` is never missing. Elsewhere
    it renames the old ``dest`` aside, renames the new one in, then deletes the old; a crash
    between the two renames leaves ``dest`` missing but ``.<name>.old-*`` complete, which
    :func:`recover_directory` restores.
    """
    dest = Path(dest)
    dest.parent.mkdir(parents=True, exist_ok=True)
    if dest.exists() and not overwrite:
        raise FileExistsError(f"{dest} exists")
    tmp = Path(tempfile.mkdtemp(prefix=f".{dest.name}.new-", dir=dest.parent))
    try:
        yield tmp
        for root, _dirs, files in os.walk(tmp):
            for name in files:
                fd = os.open(os.path.join(root, name), os.O_RDONLY)
                try:
                    os.fsync(fd)
                finally:
                    os.close(fd)
            fsync_dir(Path(root))
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    if dest.exists() and _exchange(tmp, dest):
        # tmp now holds the previous version; dest never went missing
        fsync_dir(dest.parent)
        shutil.rmtree(tmp, ignore_errors=True)
        return
    old = None
    if dest.exists():
        old = Path(tempfile.mkdtemp(prefix=f".{dest.name}.old-", dir=dest.parent))
        os.rmdir(old)
        os.replace(dest, old)
    os.replace(tmp, dest)
    fsync_dir(dest.parent)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


_RENAME_EXCHANGE = 2
_AT_FDCWD = -100


def _exchange(a: Path, b: Path) -> bool:
    """Atomically swap two paths with Linux renameat2(RENAME_EXCHANGE); False if unsupported."""
    if not hasattr(os, "uname") or os.uname().sysname != "Linux":
        return False
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        fn = libc.renameat2
    except (OSError, AttributeError):
        return False
    fn.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
    rc: int = fn(_AT_FDCWD, os.fsencode(a), _AT_FDCWD, os.fsencode(b), _RENAME_EXCHANGE)
    return rc == 0


def recover_directory(dest: Path) -> None:
    """Undo a swap that a crash interrupted: restore ``.<name>.old-*`` when ``dest`` is missing,
    and delete leftover ``.<name>.new-*`` / ``.old-*`` directories."""
    dest = Path(dest)
    parent = dest.parent
    if not parent.is_dir():
        return
    olds = sorted(parent.glob(f".{dest.name}.old-*"), key=lambda p: p.stat().st_mtime)
    if not dest.exists() and olds:
        os.replace(olds.pop(), dest)
        fsync_dir(parent)
    for leftover in [*olds, *parent.glob(f".{dest.name}.new-*")]:
        shutil.rmtree(leftover, ignore_errors=True)
