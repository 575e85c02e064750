"""Atomic file and directory output: nothing half-written is ever visible under its final name."""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path

from uav_synth.errors import UavSynthError


class OutputError(UavSynthError, OSError):
    """An output path that cannot be written."""


def _umask() -> int:
    umask = os.umask(0)
    os.umask(umask)
    return umask


def _file_mode() -> int:
    """The mode a plain ``open()`` would give a new file (mkstemp's files are 0600)."""
    return 0o666 & ~_umask()


def _check_parent(path: Path) -> Path:
    parent = path.resolve().parent
    try:
        parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        msg = f'cannot create output folder {parent}: {exc.strerror or exc}'
        raise OutputError(msg) from exc
    if not os.access(parent, os.W_OK):
        msg = f'output folder {parent} is not writable'
        raise OutputError(msg)
    return parent


def atomic_write_bytes(path: str | Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` through a temporary file in the same folder, then rename."""
    path = Path(path)
    parent = _check_parent(path)
    fd, tmp = tempfile.mkstemp(prefix=f'.{path.name}.', suffix='.tmp', dir=parent)
    try:
        os.chmod(tmp, _file_mode())
        with os.fdopen(fd, 'wb') as handle:
            handle.write(data)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    return path


def atomic_write_text(path: str | Path, text: str) -> Path:
    """Write ``text`` (UTF-8) atomically; see :func:`atomic_write_bytes`."""
    return atomic_write_bytes(path, text.encode('utf-8'))


@contextlib.contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """Yield a temporary file path beside ``path``; rename it onto ``path`` on success.

    For writers that want a file name (``np.savez``, ``matplotlib.savefig``, rosbags): the
    caller writes to the yielded path; on an exception the temporary file is removed and
    ``path`` keeps whatever it held before.
    """
    path = Path(path)
    parent = _check_parent(path)
    fd, tmp = tempfile.mkstemp(prefix=f'.{path.stem}.', suffix=path.suffix or '.tmp',
                               dir=parent)
    os.close(fd)
    tmp_path = Path(tmp)
    os.chmod(tmp_path, _file_mode())
    try:
        yield tmp_path
        os.replace(tmp_path, path)
    finally:
        with contextlib.suppress(OSError):
            tmp_path.unlink()


@contextlib.contextmanager
def atomic_directory(path: str | Path, *, overwrite: bool = False) -> Iterator[Path]:
    """Yield an empty temporary folder beside ``path``; move it onto ``path`` on success.

    An interrupted run leaves only a hidden ``.<name>.*.partial`` folder, never a folder that
    looks complete. An existing ``path`` is replaced only with ``overwrite=True`` (and only
    after the new one is complete).

    Raises:
        OutputError: If ``path`` exists and ``overwrite`` is false, or it cannot be written.
    """
    path = Path(path)
    if path.exists() and not overwrite:
        msg = f'output {path} already exists (pass overwrite to replace it)'
        raise OutputError(msg)
    parent = _check_parent(path)
    tmp = Path(tempfile.mkdtemp(prefix=f'.{path.name}.', suffix='.partial', dir=parent))
    os.chmod(tmp, 0o777 & ~_umask())  # as mkdir() would (mkdtemp's folders are 0700)
    try:
        yield tmp
        if path.exists():
            old = Path(tempfile.mkdtemp(prefix=f'.{path.name}.', suffix='.old', dir=parent))
            os.replace(path, old / path.name)
            os.replace(tmp, path)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, path)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
