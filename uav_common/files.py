"""Atomic file and directory output: nothing half-written is ever visible under its final name.

An output folder is replaced (``overwrite``) only when it is recognisably the same tool's own
output (:class:`OutputKind`: its signature file and nothing but the entries the tool writes);
a regular file, a folder with anything else in it, the working folder and its parents are
refused with one line. An empty folder is reused without ``overwrite`` (nothing is lost).
"""

from __future__ import annotations

import contextlib
import errno
import fnmatch
import glob
import os
import shutil
import tempfile
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

from uav_common.errors import UavTrajError


class OutputError(UavTrajError, OSError):
    """An output path that cannot be written."""


@dataclass(frozen=True)
class OutputKind:
    """What a tool's own output folder holds, so that ``--overwrite`` replaces nothing else.

    Attributes:
        name: What the output is (``dataset``, ``bag``, ...), for messages.
        signature: A file every such folder holds (``manifest.json``, ``metadata.yaml``).
        entries: ``fnmatch`` patterns of every top-level entry the tool writes; anything
            else makes the folder foreign.
        check: Optional test of the signature file's content (True = ours).
    """

    name: str
    signature: str
    entries: tuple[str, ...]
    check: Callable[[Path], bool] | None = None

    def foreign(self, folder: Path) -> str | None:
        """Why ``folder`` is not this kind's output (None if it is)."""
        signature = folder / self.signature
        if not signature.is_file():
            return f'it holds no {self.signature}, so it is not a {self.name} this tool wrote'
        try:
            ours = self.check is None or self.check(signature)
        except (OSError, ValueError, UnicodeDecodeError):
            ours = False
        if not ours:
            return f'its {self.signature} is not a {self.name} this tool wrote'
        for entry in sorted(os.listdir(folder)):
            if not any(fnmatch.fnmatchcase(entry, pattern) for pattern in self.entries):
                return f'it holds {entry!r}, which this tool does not write'
        return None


def _umask() -> int:
    umask = os.umask(0)
    os.umask(umask)
    return umask


def _file_mode() -> int:
    """The mode a plain ``open()`` would give a new file (mkstemp's files are 0600)."""
    return 0o666 & ~_umask()


def _resolved(given: Path) -> Path:
    """``given`` resolved, or an :class:`OutputError` if it is relative and the working
    folder no longer exists (it was deleted while the command ran, or before)."""
    try:
        return given.resolve()
    except FileNotFoundError as exc:  # (what os.getcwd raises for a deleted folder)
        msg = (f'cannot place the output {given}: the working folder no longer exists '
               '(run from an existing folder, or pass an absolute path)')
        raise OutputError(msg) from exc


def _working_folder() -> Path | None:
    """The working folder, resolved; None if it no longer exists."""
    try:
        return Path.cwd().resolve()
    except FileNotFoundError:
        return None


def _check_parent(path: Path) -> Path:
    parent = _resolved(path).parent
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


def check_output_folder(path: str | Path, kind: OutputKind, *, overwrite: bool) -> Path:
    """Refuse an output folder that cannot be (re)placed; return it resolved.

    Call it before long work, so that a bad ``--out`` fails at once; :func:`atomic_directory`
    calls it again just before it replaces anything.

    Raises:
        OutputError: ``path`` is the working folder or one of its parents, is not a folder,
            exists (non-empty) without ``overwrite``, or is not ``kind``'s output.
    """
    given = Path(path)
    resolved = _resolved(given)
    cwd = _working_folder()  # (a deleted one is neither the output nor inside it)
    if cwd is not None and (resolved == cwd or resolved in cwd.parents):
        msg = (f'refusing to write the {kind.name} onto {given} (the working folder or a '
               'parent of it); pass a new folder')
        raise OutputError(msg)
    if given.is_symlink():
        msg = f'output {given} is a symbolic link; refusing to replace it'
        raise OutputError(msg)
    if not os.path.lexists(resolved):
        return resolved
    if not resolved.is_dir():
        msg = f'output {given} exists and is not a folder; refusing to replace it'
        raise OutputError(msg)
    if not any(resolved.iterdir()):
        return resolved  # an empty folder: nothing to lose
    if not overwrite:
        msg = f'output {given} already exists (pass --overwrite to replace it)'
        raise OutputError(msg)
    reason = kind.foreign(resolved)
    if reason is not None:
        msg = f'refusing to overwrite {given}: {reason}'
        raise OutputError(msg)
    return resolved


def check_writable_folder(path: str | Path, option: str = '--out') -> Path:
    """Refuse at once an output folder that files cannot be written into; return it resolved.

    For tools that write files into a folder one by one (no :class:`OutputKind`): the folder
    must be one, or be creatable in a writable folder. Nothing is created.

    Raises:
        OutputError: ``path`` exists and is not a folder, or cannot be created or written.
    """
    given = Path(path)
    resolved = _resolved(given)
    if os.path.lexists(resolved) and not resolved.is_dir():
        msg = f'{option} {given} exists and is not a folder'
        raise OutputError(msg)
    existing = resolved
    while not existing.exists():
        existing = existing.parent
    if not existing.is_dir():
        msg = f'{option} {given} cannot be created: {existing} is not a folder'
        raise OutputError(msg)
    if not os.access(existing, os.W_OK | os.X_OK):
        msg = f'{option} {given}: folder {existing} is not writable'
        raise OutputError(msg)
    return resolved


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
    """Remove ``.<name>.<pid>.*.partial`` folders of processes that no longer run."""
    removed = []
    prefix = f'.{name}.'
    for entry in parent.glob(f'{glob.escape(prefix)}*.partial'):
        pid_text = entry.name[len(prefix):].split('.', 1)[0]
        if pid_text.isdigit() and entry.is_dir() and not entry.is_symlink() \
                and not pid_alive(int(pid_text)):
            shutil.rmtree(entry, ignore_errors=True)
            removed.append(entry)
    return removed


@contextlib.contextmanager
def atomic_directory(path: str | Path, kind: OutputKind, *,
                     overwrite: bool = False) -> Iterator[Path]:
    """Yield an empty temporary folder beside ``path``; move it onto ``path`` on success.

    An interrupted run leaves only a hidden ``.<name>.<pid>.*.partial`` folder, never a folder
    that looks complete; the next run into the same folder removes those of dead processes.
    An existing ``path`` is replaced only with ``overwrite=True``, only if it is ``kind``'s
    output (see :func:`check_output_folder`), and only after the new one is complete.

    Raises:
        OutputError: If ``path`` cannot be replaced or written.
    """
    given = Path(path)
    resolved = check_output_folder(given, kind, overwrite=overwrite)
    parent = _check_parent(resolved)
    remove_stale_partials(parent, resolved.name)
    tmp = Path(tempfile.mkdtemp(prefix=f'.{resolved.name}.{os.getpid()}.', suffix='.partial',
                                dir=parent))
    os.chmod(tmp, 0o777 & ~_umask())  # as mkdir() would (mkdtemp's folders are 0700)
    old: Path | None = None
    try:
        yield tmp
        check_output_folder(given, kind, overwrite=overwrite)  # it may have changed meanwhile
        if os.path.lexists(resolved):
            old = Path(tempfile.mkdtemp(prefix=f'.{resolved.name}.{os.getpid()}.',
                                        suffix='.partial', dir=parent))
            _move(resolved, old / resolved.name)
            try:
                _move(tmp, resolved)
            except OutputError:
                os.replace(old / resolved.name, resolved)  # put the previous output back
                raise
        else:
            _move(tmp, resolved)
    finally:
        for leftover in (tmp, old):
            if leftover is not None and leftover.exists():
                shutil.rmtree(leftover, ignore_errors=True)


def _move(source: Path, target: Path) -> None:
    try:
        os.replace(source, target)
    except OSError as exc:
        reason = 'it is in use' if exc.errno == errno.EBUSY else exc.strerror or str(exc)
        msg = f'cannot move {source} to {target}: {reason}'
        raise OutputError(msg) from exc
