"""Register an editable install (``pip install -e .``) in the ament index of its prefix.

``pip install -e`` installs no data_files, so after it neither ``ros2 run uav_predict
predictor`` nor ``ament_index_python`` knows the packages. This writes into the prefix (default:
this interpreter's, the venv of ``scripts/setup.sh``) what setup.py's data_files give a regular
install, for both ROS 2 package names:

* ``share/ament_index/resource_index/packages/<package>`` (the marker ros2cli looks up),
* ``share/<package>/package.xml``: the top-level manifest with ``<name>`` set to ``<package>``
  (as setup.py's install_data writes it),
* ``share/<package>/launch/*.launch.py`` and ``share/<package>/config/*.yaml|*.xml|*.rviz``
  as symlinks into the source tree (an editable install: edits of the checkout's config apply
  without reinstalling),
* ``lib/<package>/<executable>`` for every file of ``ros_executables/<package>/``: the same
  scripts with the shebang pointed at the venv's interpreter (as setup.py's install_data
  does), executable.

Idempotent: files already right are left alone; links and scripts this installed whose
source is gone are removed. Run ``python -m launch_scripts.install_index [--prefix P]``; then
``AMENT_PREFIX_PATH=<prefix>`` makes ``ament_index_python`` (and ros2cli) find the packages.
"""

from __future__ import annotations

import argparse
import os
import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
ROS_PACKAGES = ('uav_synth', 'uav_predict')
#: Kernels truncate long shebang lines: beyond this (or with a space) use an sh trampoline.
MAX_SHEBANG = 120
#: First line of every script this writes, after the shebang (how stale ones are recognised).
MARK = '# installed by launch_scripts.install_index (editable install)'


def shebang(python: str) -> str:
    """The head of a script run by ``python`` (same rule as setup.py's install_data)."""
    if len(python) < MAX_SHEBANG and ' ' not in python:
        return f'#!{python}\n'
    return f"#!/bin/sh\n'''exec' \"{python}\" \"$0\" \"$@\"\n' '''\n"


def share_links(root: Path = ROOT) -> dict[str, Path]:
    """``{path under the prefix: source file}`` of the share files of both packages."""
    links: dict[str, Path] = {}
    for package in ROS_PACKAGES:
        for path in sorted((root / 'launch_scripts').glob('*.launch.py')):
            links[f'share/{package}/launch/{path.name}'] = path
        for pattern in ('*.yaml', '*.xml', '*.rviz'):
            for path in sorted((root / 'config').glob(pattern)):
                if path.is_file():
                    links[f'share/{package}/config/{path.name}'] = path
    return links


def executables(python: str, root: Path = ROOT) -> dict[str, str]:
    """``{path under the prefix: script text}`` of every ``lib/<package>/<executable>``."""
    scripts: dict[str, str] = {}
    for package in ROS_PACKAGES:
        for path in sorted((root / 'ros_executables' / package).glob('*')):
            if not path.is_file():
                continue
            text = path.read_text(encoding='utf-8')
            body = text.split('\n', 1)[1] if text.startswith('#!') else text
            scripts[f'lib/{package}/{path.name}'] = shebang(python) + MARK + '\n' + body
    return scripts


def manifests(root: Path = ROOT) -> dict[str, str]:
    """``{path under the prefix: text}`` of each ``share/<package>/package.xml``: the
    top-level manifest named after its package, marked :data:`MARK` (in a comment)."""
    text = (root / 'package.xml').read_text(encoding='utf-8')
    out = {}
    for package in ROS_PACKAGES:
        renamed, count = re.subn(r'<name>[^<]*</name>', f'<name>{package}</name>', text, count=1)
        if not count:
            msg = f'{root / "package.xml"} has no <name> element'
            raise OSError(msg)
        out[f'share/{package}/package.xml'] = renamed.replace(
            '<package ', f'<!-- {MARK.lstrip("# ")} -->\n<package ', 1)
    return out


def _write(path: Path, text: str, mode: int) -> bool:
    if path.is_file() and not path.is_symlink() and path.read_text(encoding='utf-8') == text:
        if path.stat().st_mode & 0o777 != mode:
            path.chmod(mode)
            return True
        return False
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f'.{path.name}.tmp{os.getpid()}')
    tmp.write_text(text, encoding='utf-8')
    tmp.chmod(mode)
    tmp.replace(path)
    return True


def _link(path: Path, source: Path) -> bool:
    if path.is_symlink() and Path(os.readlink(path)) == source:
        return False
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f'.{path.name}.tmp{os.getpid()}')
    tmp.unlink(missing_ok=True)
    tmp.symlink_to(source)
    tmp.replace(path)
    return True


def _remove_stale(prefix: Path, root: Path, keep: set[str]) -> list[str]:
    """Links into ``root`` and scripts marked :data:`MARK` under the packages' folders that
    are no longer installed (their source is gone)."""
    removed = []
    for package in ROS_PACKAGES:
        for folder in (prefix / 'share' / package, prefix / 'lib' / package):
            if not folder.is_dir():
                continue
            for path in sorted(folder.rglob('*')):
                relative = path.relative_to(prefix).as_posix()
                if relative in keep or not (path.is_symlink() or path.is_file()):
                    continue
                ours = (path.is_symlink() and str(os.readlink(path)).startswith(str(root)))
                if not ours and path.is_file():
                    ours = MARK.lstrip('# ') in path.read_text(encoding='utf-8',
                                                               errors='replace')[:400]
                if ours:
                    path.unlink()
                    removed.append(relative)
    return removed


def install(prefix: Path, python: str | None = None, root: Path = ROOT) -> list[str]:
    """Register the packages in ``prefix``; returns the paths (under it) written or removed.

    Args:
        prefix: The install prefix (a venv).
        python: Interpreter of the executables; default ``<prefix>/bin/python`` if it exists,
            else this one.
        root: The source tree.
    """
    prefix = Path(prefix).absolute()
    if python is None:
        venv_python = prefix / 'bin' / 'python'
        python = str(venv_python) if venv_python.exists() else sys.executable
    changed = []
    marker_dir = prefix / 'share' / 'ament_index' / 'resource_index' / 'packages'
    for package in ROS_PACKAGES:
        source = root / 'resource' / package
        text = source.read_text(encoding='utf-8') if source.is_file() else ''
        if _write(marker_dir / package, text, 0o644):
            changed.append(f'share/ament_index/resource_index/packages/{package}')
    links = share_links(root)
    for relative, source in links.items():
        if _link(prefix / relative, source):
            changed.append(relative)
    scripts = executables(python, root)
    for relative, text in scripts.items():
        if _write(prefix / relative, text, 0o755):
            changed.append(relative)
    written = manifests(root)
    for relative, text in written.items():
        if _write(prefix / relative, text, 0o644):
            changed.append(relative)
    changed += _remove_stale(prefix, root, set(links) | set(scripts) | set(written))
    return changed


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog='python -m launch_scripts.install_index',
        description='register an editable install of uav-traj in the ament index of a prefix')
    parser.add_argument('--prefix', type=Path, default=Path(sys.prefix),
                        help="install prefix (default: this interpreter's, %(default)s)")
    parser.add_argument('--python', default=None,
                        help='interpreter of lib/<package>/<executable> (default: '
                             '<prefix>/bin/python)')
    args = parser.parse_args(argv)
    try:
        changed = install(args.prefix, args.python)
    except OSError as exc:
        print(f'install_index: error: {exc}', file=sys.stderr)
        return 1
    state = f'{len(changed)} file(s) updated' if changed else 'already up to date'
    print(f'uav_synth, uav_predict registered in the ament index of {args.prefix} ({state}); '
          f'ros2 run needs AMENT_PREFIX_PATH={args.prefix}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
