"""Atomic file and directory output: nothing half-written is ever visible under its final name.

Files are written to a temporary beside their target and renamed (:func:`atomic_write_bytes`,
:func:`atomic_path`); folders are built in a hidden ``.<name>.<pid>.*.partial`` folder and
moved into place once complete (:func:`atomic_directory`, :func:`atomic_entries`), replacing
an existing output only as :mod:`uav_common.output_checks` allows. An interrupted run leaves
only such hidden folders, which the next run removes for dead processes.
A write that fails for lack of space, quota or a read-only file system inside the atomic
writers is an :class:`~uav_common.output_checks.OutputError` naming the output, and leaves no
temporary behind. :func:`read_text_file` is the matching read of a UTF-8 text input.
"""

from __future__ import annotations

import contextlib
import errno
import glob
import os
import shutil
import tempfile
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path

from uav_common.output_checks import (
    OutputError,
    OutputKind,
    check_output_folder,
    check_writable_folder,
    resolved_output,
    temporary_stem,
)

#: Errors of writing, not of reading: raised while an output is written, they are reported as
#: that output's failure (one line naming it), whatever file the writer had open.
WRITE_ERRNOS = frozenset({errno.ENOSPC, errno.EDQUOT, errno.EFBIG, errno.EROFS})


def _write_error(target: Path | str, exc: OSError) -> OutputError:
    """``exc``, raised while ``target`` was written, as one line naming ``target``."""
    return OutputError(f'cannot write {target}: {exc.strerror or exc}')


def _umask() -> int:
    umask = os.umask(0)
    os.umask(umask)
    return umask


def _file_mode() -> int:
    """The mode a plain ``open()`` would give a new file (mkstemp's files are 0600)."""
    return 0o666 & ~_umask()


def _check_parent(path: Path) -> Path:
    parent = resolved_output(path).parent
    try:
        parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        msg = f'cannot create output folder {parent}: {exc.strerror or exc}'
        raise OutputError(msg) from exc
    if not parent.is_dir():
        msg = f'cannot create output folder {parent}: not a directory'
        raise OutputError(msg)
    if not os.access(parent, os.W_OK):
        msg = f'output folder {parent} is not writable'
        raise OutputError(msg)
    return parent


def read_text_file(path: str | Path, *, what: str, error: type[Exception]) -> str:
    """The UTF-8 text of ``path``.

    Raises:
        error: One line naming ``what`` and ``path`` when the file cannot be read or is not
            UTF-8 (with the first bad byte and its offset).
    """
    try:
        raw = Path(path).read_bytes()
    except OSError as exc:
        msg = f'cannot read {what} {path}: {exc.strerror or exc}'
        raise error(msg) from exc
    try:
        return raw.decode('utf-8')
    except UnicodeDecodeError as exc:
        msg = (f'{what} {path} is not UTF-8 text (byte 0x{raw[exc.start]:02x} at offset '
               f'{exc.start})')
        raise error(msg) from exc


def atomic_write_bytes(path: str | Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` through a temporary file in the same folder, then rename."""
    path = Path(path)
    parent = _check_parent(path)
    try:
        fd, tmp = tempfile.mkstemp(prefix=f'.{temporary_stem(path.name)}.', suffix='.tmp',
                                   dir=parent)
    except OSError as exc:
        raise _write_error(path, exc) from exc
    try:
        os.chmod(tmp, _file_mode())
        with os.fdopen(fd, 'wb') as handle:
            handle.write(data)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp, path)
    except BaseException as exc:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        if isinstance(exc, OSError) and not isinstance(exc, OutputError):
            raise _write_error(path, exc) from exc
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
    ``path`` keeps whatever it held before. A write error of :data:`WRITE_ERRNOS` (a full
    disk) is raised as an :class:`OutputError` naming ``path``.
    """
    path = Path(path)
    parent = _check_parent(path)
    try:
        fd, tmp = tempfile.mkstemp(prefix=f'.{temporary_stem(path.stem)}.',
                                   suffix=path.suffix or '.tmp', dir=parent)
    except OSError as exc:
        raise _write_error(path, exc) from exc
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        with _written_as(path, lambda: ()):
            os.chmod(tmp_path, _file_mode())
            yield tmp_path
            os.replace(tmp_path, path)
    finally:
        with contextlib.suppress(OSError):
            tmp_path.unlink()


@contextlib.contextmanager
def new_folder(path: str | Path) -> Iterator[Path]:
    """Yield ``path`` as a folder, created (with the missing parents) if need be; on an
    exception the folders created here are removed again if they are still empty, so that a
    failed writer leaves no empty output folder behind (nothing else is ever removed).

    Raises:
        OutputError: If the folder cannot be created.
    """
    given = Path(path)
    resolved = resolved_output(given)
    created = []
    missing = resolved
    while not os.path.lexists(missing) and missing != missing.parent:
        created.append(missing)  # the deepest first
        missing = missing.parent
    try:
        resolved.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        msg = f'cannot create output folder {given}: {exc.strerror or exc}'
        raise OutputError(msg) from exc
    try:
        yield resolved
    except BaseException:
        for folder in created:
            with contextlib.suppress(OSError):
                folder.rmdir()
        raise


def pid_alive(pid: int) -> bool:
    """Whether ``pid`` is a process (a zombie too)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def remove_stale_partials(parent: Path, name: str) -> list[Path]:
    """Remove ``.<name>.<pid>.*.partial`` folders of processes that no longer run (``name``
    as the temporaries' names keep it, see :func:`atomic_directory`)."""
    removed = []
    prefix = f'.{temporary_stem(name)}.'
    for entry in parent.glob(f'{glob.escape(prefix)}*.partial'):
        pid_text = entry.name[len(prefix):].split('.', 1)[0]
        if pid_text.isdigit() and entry.is_dir() and not entry.is_symlink() \
                and not pid_alive(int(pid_text)):
            shutil.rmtree(entry, ignore_errors=True)
            removed.append(entry)
    return removed


def _partial(parent: Path, name: str) -> Path:
    """A new empty ``parent/.<name>.<pid>.XXXXXXXX.partial`` folder, mode as mkdir() gives."""
    try:
        tmp = Path(tempfile.mkdtemp(prefix=f'.{temporary_stem(name)}.{os.getpid()}.',
                                    suffix='.partial', dir=parent))
    except OSError as exc:
        raise _write_error(parent / name, exc) from exc
    os.chmod(tmp, 0o777 & ~_umask())  # (mkdtemp's folders are 0700)
    return tmp


def _as_output_error(exc: OSError, given: Path) -> OSError:
    """``exc`` raised while ``given`` was written: a :data:`WRITE_ERRNOS` error (also one an
    inner writer already reported, naming its temporary file) as an :class:`OutputError`
    naming ``given``; any other as it is."""
    cause: BaseException | None = exc
    while isinstance(cause, OutputError):
        cause = cause.__cause__
    if not isinstance(cause, OSError) or cause.errno not in WRITE_ERRNOS:
        return exc
    return _write_error(given, cause)


@contextlib.contextmanager
def _written_as(given: Path, leftovers: Callable[[], Sequence[Path | None]]) -> Iterator[None]:
    """Report a write error of the block as :func:`_as_output_error` does for ``given``, and
    remove the temporary folders ``leftovers()`` names afterwards, whatever happened."""
    try:
        yield
    except OSError as exc:
        error = _as_output_error(exc, given)
        if error is exc:
            raise
        raise error from exc
    finally:
        for leftover in leftovers():
            if leftover is not None and leftover.exists():
                shutil.rmtree(leftover, ignore_errors=True)


@contextlib.contextmanager
def atomic_directory(path: str | Path, kind: OutputKind, *,
                     overwrite: bool = False) -> Iterator[Path]:
    """Yield an empty temporary folder beside ``path``; move it onto ``path`` on success.

    An interrupted run leaves only a hidden ``.<name>.<pid>.*.partial`` folder, never a folder
    that looks complete; the next run into the same folder removes those of dead processes.
    An existing ``path`` is replaced only with ``overwrite=True``, only if it is ``kind``'s
    output (see :func:`check_output_folder`), and only after the new one is complete. On an
    exception the temporary folder is removed.

    Raises:
        OutputError: If ``path`` cannot be replaced or written (also for a write error of
            :data:`WRITE_ERRNOS`, such as a full disk, raised while the caller writes).
    """
    given = Path(path)
    resolved = check_output_folder(given, kind, overwrite=overwrite)
    parent = _check_parent(resolved)
    remove_stale_partials(parent, resolved.name)
    tmp = _partial(parent, resolved.name)
    old: Path | None = None
    with _written_as(given, lambda: (tmp, old)):
        yield tmp
        # it may have changed meanwhile (no probe: the work is done, the folder was writable)
        check_output_folder(given, kind, overwrite=overwrite, probe=False)
        if os.path.lexists(resolved):
            old = _partial(parent, resolved.name)
            _move(resolved, old / resolved.name)
            try:
                _move(tmp, resolved)
            except OutputError:
                os.replace(old / resolved.name, resolved)  # put the previous output back
                raise
        else:
            _move(tmp, resolved)


@contextlib.contextmanager
def atomic_entries(path: str | Path, names: Sequence[str], kind: OutputKind, *,
                   overwrite: bool = False) -> Iterator[Path]:
    """Yield an empty temporary folder to write the entries ``names`` of the folder ``path``
    into (each one ``kind``'s output); on success they appear in ``path`` as a set.

    A ``path`` that does not exist yet is the temporary folder itself, moved into place in
    one rename: the entries appear all at once or not at all, and an interrupted run leaves
    only a hidden ``.<name>.<pid>.*.partial`` folder beside it. An existing ``path`` may hold
    anything else (it is never touched); the temporary folder is then a hidden
    ``.<kind>s.<pid>.*.partial`` inside it, and only after every entry is complete are they
    moved into place, one rename each (if one fails, those already moved are taken back and
    the entries they replaced restored). The next run removes such folders of dead processes.
    An existing entry is replaced only with ``overwrite=True`` and only if it is ``kind``'s
    output (see :func:`check_output_folder`).

    Raises:
        OutputError: If ``path`` or one of the entries cannot be (re)placed or written (also
            for a write error of :data:`WRITE_ERRNOS`, such as a full disk).
    """
    given = Path(path)
    resolved = check_writable_folder(given)
    targets = [resolved / name for name in names]
    for target in targets:
        check_output_folder(target, kind, overwrite=overwrite, probe=False)
    fresh = not os.path.lexists(resolved)
    if fresh:
        parent = _check_parent(resolved)
        remove_stale_partials(parent, resolved.name)
        tmp = _partial(parent, resolved.name)
    else:
        remove_stale_partials(resolved, f'{kind.name}s')
        tmp = _partial(resolved, f'{kind.name}s')
    old: Path | None = None
    with _written_as(given, lambda: (tmp, old)):
        yield tmp
        if fresh and not os.path.lexists(resolved):
            _move(tmp, resolved)
            return
        for target in targets:  # they may have changed meanwhile
            check_output_folder(target, kind, overwrite=overwrite, probe=False)
        old = _partial(resolved, f'{kind.name}s')
        _move_set(tmp, old, targets)


def _move_set(new: Path, old: Path, targets: Sequence[Path]) -> None:
    """Move ``new/<name>`` onto every target, the previous one into ``old``; all or none."""
    moved: list[Path] = []
    replaced: list[Path] = []
    try:
        for target in targets:
            if os.path.lexists(target):
                _move(target, old / target.name)
                replaced.append(target)
            _move(new / target.name, target)
            moved.append(target)
    except OutputError:
        with contextlib.suppress(OSError):
            for target in reversed(moved):
                os.replace(target, new / target.name)
            for target in reversed(replaced):
                os.replace(old / target.name, target)
        raise


def _move(source: Path, target: Path) -> None:
    try:
        os.replace(source, target)
    except OSError as exc:
        reason = 'it is in use' if exc.errno == errno.EBUSY else exc.strerror or str(exc)
        msg = f'cannot move {source} to {target}: {reason}'
        raise OutputError(msg) from exc
