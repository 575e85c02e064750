"""No tracked file names a path of the machine it was made on.

Every file ``git ls-files`` lists (binary files skipped) is scanned for the absolute path of
the folder that holds the project (followed by ``/``) and for users' home folders (under
``home`` on Linux, ``Users`` on macOS). Paths in committed files must be relative to the
project root (or just a name), so a checkout works, and tells nothing, anywhere else.
"""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import pytest

PROJECT_ROOT = Path(__file__).resolve().parents[1]
PARENT = PROJECT_ROOT.parent

# Binary by name; anything else holding a NUL byte in its first 8 kB is binary too.
BINARY_SUFFIXES = frozenset({
    '.png', '.jpg', '.jpeg', '.gif', '.pdf', '.mcap', '.db3', '.pt', '.pth', '.npz', '.npy',
    '.pkl', '.gz', '.zip', '.tar', '.bz2', '.xz', '.so', '.pyc',
})

# A user's home folder: home/<user>/ or Users/<user>/ after a leading slash (not the bare
# home folder alone).
HOME_PATTERN = re.compile(r'(?<![\w.\-~])/(?:home|Users)/[A-Za-z0-9_.\-]+/')


def _parent_pattern(parent: Path) -> re.Pattern | None:
    """The project's parent folder as an absolute path followed by '/' (None for '/')."""
    text = str(parent)
    if text in ('/', '') or parent == Path(parent.anchor):
        return None  # the project sits at the file system root: nothing machine-specific
    # Not a piece of a longer path or of a URL ("../x/<parent>/" or "https://host/<parent>/").
    return re.compile(r'(?<![\w.\-/~:])' + re.escape(text.rstrip('/')) + '/')


def _tracked_files() -> list[str]:
    if shutil.which('git') is None:
        pytest.skip('git is not installed')
    if not (PROJECT_ROOT / '.git').exists():
        pytest.skip(f'{PROJECT_ROOT} is not a git checkout')
    try:
        out = subprocess.run(
            ['git', 'ls-files', '-z'], cwd=PROJECT_ROOT, capture_output=True, check=True,
            timeout=60,
        ).stdout
    except (OSError, subprocess.SubprocessError) as exc:
        pytest.skip(f'git ls-files failed: {exc}')
    return [name for name in out.decode('utf-8', errors='replace').split('\0') if name]


def _text(path: Path) -> str | None:
    """The file decoded as UTF-8, or None for a binary / missing file."""
    if path.suffix.lower() in BINARY_SUFFIXES or not path.is_file():
        return None
    data = path.read_bytes()
    if b'\0' in data[:8192]:
        return None
    return data.decode('utf-8', errors='replace')


def find_machine_paths(root: Path, names: list[str], parent: Path) -> list[str]:
    """``file:line: text`` for every line of the named files that holds a machine path."""
    patterns = [HOME_PATTERN]
    parent_pattern = _parent_pattern(parent)
    if parent_pattern is not None:
        patterns.append(parent_pattern)
    found = []
    for name in names:
        text = _text(root / name)
        if text is None:
            continue
        for number, line in enumerate(text.splitlines(), start=1):
            if any(pattern.search(line) for pattern in patterns):
                found.append(f'{name}:{number}: {line.strip()[:160]}')
    return found


def test_no_tracked_file_holds_a_machine_path():
    found = find_machine_paths(PROJECT_ROOT, _tracked_files(), PARENT)
    assert not found, (
        f'machine-specific absolute paths (under {PARENT}/ or a home folder) in tracked '
        'files; make them relative to the project root:\n' + '\n'.join(found)
    )


def test_the_scan_finds_what_it_should(tmp_path):
    parent = tmp_path / 'machine'
    files = {
        'a.yaml': f'data: {parent}/shared/data/x.txt\n',
        # Split so that this file itself holds no home folder path.
        'b.md': 'see /home/' + 'alice/notes.md\n',
        'c.py': "p = '/" + 'Users/' + "bob/x'\n",
        'ok.md': (
            'data: ../shared/data/x.txt\nhttps://example.org/machine/x\n/home/ alone\n'
            f'{parent}\n'  # the folder itself, not a path inside it
        ),
        'img.png': f'{parent}/x',
        'blob.bin': f'\0{parent}/x',
    }
    for name, content in files.items():
        (tmp_path / name).write_text(content, encoding='utf-8')
    found = find_machine_paths(tmp_path, [*sorted(files), 'missing.txt'], parent)
    assert [entry.split(':')[0] for entry in found] == ['a.yaml', 'b.md', 'c.py']
    assert found[0].startswith('a.yaml:1: ')
    assert _parent_pattern(Path('/')) is None
