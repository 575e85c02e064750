"""Output checks: refuse a bad output path at once, before the work, with one line.

An output folder is replaced (``overwrite``) only when it is recognisably the same tool's own
output (:class:`OutputKind`: its signature file and nothing but the entries the tool writes);
a regular file, a folder with anything else in it, the working folder and its parents are
refused with one line. An empty folder is reused without ``overwrite`` (nothing is lost).

The checks (:func:`check_output_folder`, :func:`check_writable_folder`,
:func:`check_output_file`) run before the work: besides the permission bits (which root
ignores, and which do not show a read-only mount) they create and remove a hidden probe folder
where the output will go, and they refuse a path component longer than the file system allows.
The atomic writers of :mod:`uav_common.files` run them again before they replace anything.
"""

from __future__ import annotations

import contextlib
import fnmatch
import os
import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from uav_common.errors import UavTrajError


class OutputError(UavTrajError, OSError):
    """An output path that cannot be written."""


#: Bytes of an output's name kept in its temporaries' names (``.<name>.<pid>.XXXXXXXX.partial``
#: must stay within the usual 255-byte limit of one path component).
_STEM_BYTES = 200


def temporary_stem(name: str) -> str:
    """``name`` cut to at most ``_STEM_BYTES`` bytes, for the names of its temporaries."""
    raw = os.fsencode(name)
    return name if len(raw) <= _STEM_BYTES else os.fsdecode(raw[:_STEM_BYTES])


def _nearest_existing(path: Path) -> Path:
    while not os.path.lexists(path) and path != path.parent:
        path = path.parent
    return path


def _check_name_lengths(given: Path, resolved: Path) -> None:
    """Refuse a component of ``resolved`` longer than its file system's limit (``os.stat``
    would only say it does not exist, and the writer would fail after the work)."""
    try:
        limit = os.pathconf(_nearest_existing(resolved), 'PC_NAME_MAX')
    except (OSError, ValueError):
        limit = 255
    for part in resolved.parts[1:]:
        size = len(os.fsencode(part))
        if size > limit:
            msg = (f'cannot write {given}: the name {part[:40]!r}... is {size} bytes long, '
                   f'more than the {limit} a file name may have')
            raise OutputError(msg)


def _probe(folder: Path, name: str, what: str) -> None:
    """Create and remove a hidden folder in ``folder`` (an existing folder), or raise an
    :class:`OutputError` naming ``what``: only trying tells whether it is writable."""
    try:
        probe = tempfile.mkdtemp(prefix=f'.{temporary_stem(name)}.{os.getpid()}.',
                                 suffix='.partial', dir=folder)
    except OSError as exc:
        msg = f'cannot write {what}: folder {folder} is not writable ({exc.strerror or exc})'
        raise OutputError(msg) from exc
    with contextlib.suppress(OSError):
        os.rmdir(probe)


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


def resolved_output(given: Path) -> Path:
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


def check_output_folder(path: str | Path, kind: OutputKind, *, overwrite: bool,
                        probe: bool = True) -> Path:
    """Refuse an output folder that cannot be (re)placed; return it resolved.

    Call it before long work, so that a bad ``--out`` fails at once; :func:`atomic_directory`
    calls it again just before it replaces anything. Nothing is left behind: with ``probe``
    a hidden folder is created and removed where the output's temporary folder will go (in
    the nearest existing folder on the way there).

    Raises:
        OutputError: ``path`` is the working folder or one of its parents, is not a folder,
            exists (non-empty) without ``overwrite``, is not ``kind``'s output, has a name
            too long for its file system, or (``probe``) its folder cannot be written.
    """
    resolved = _check_output_folder(Path(path), kind, overwrite=overwrite)
    if probe:
        _probe(_nearest_existing(resolved.parent), resolved.name, str(path))
    return resolved


def _check_output_folder(given: Path, kind: OutputKind, *, overwrite: bool) -> Path:
    resolved = resolved_output(given)
    _check_name_lengths(given, resolved)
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
    must be one, or be creatable in a writable folder. Nothing is left behind (a hidden probe
    folder is created and removed in the nearest existing folder on the way).

    Raises:
        OutputError: ``path`` exists and is not a folder, has a name too long for its file
            system, or cannot be created or written.
    """
    given = Path(path)
    resolved = resolved_output(given)
    _check_name_lengths(given, resolved)
    if os.path.lexists(resolved) and not resolved.is_dir():
        msg = f'{option} {given} exists and is not a folder'
        raise OutputError(msg)
    existing = resolved
    while not existing.exists():
        existing = existing.parent
    if not existing.is_dir():
        msg = f'{option} {given} cannot be created: {existing} is not a folder'
        raise OutputError(msg)
    _probe(existing, resolved.name, f'{option} {given}')
    return resolved


def check_output_file(path: str | Path, option: str) -> Path:
    """Refuse at once an output file that cannot be written (atomically, beside itself);
    return it resolved. Nothing is left behind.

    Raises:
        OutputError: ``path`` is a folder, has a name too long for its file system, or its
            folder cannot be created or written.
    """
    given = Path(path)
    resolved = resolved_output(given)
    _check_name_lengths(given, resolved)
    if resolved.is_dir():
        msg = f'{option} {given} is a folder, not a file'
        raise OutputError(msg)
    existing = _nearest_existing(resolved.parent)
    if not existing.is_dir():
        msg = f'{option} {given} cannot be created: {existing} is not a folder'
        raise OutputError(msg)
    _probe(existing, resolved.name, f'{option} {given}')
    return resolved
