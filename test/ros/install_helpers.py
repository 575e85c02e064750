"""Helpers of the install tests: the source tree an install is built from, manifest names."""

from __future__ import annotations

import shutil
from pathlib import Path
from xml.etree import ElementTree

#: What setup.py builds from (the rest of the checkout is not part of an install).
SOURCES = ('setup.py', 'setup.cfg', 'pyproject.toml', 'package.xml', 'resource', 'uav_common',
           'uav_synth', 'uav_predict', 'launch_scripts', 'ros_executables', 'config')


def copy_sources(project_root: Path, dest: Path) -> Path:
    """Copy :data:`SOURCES` of ``project_root`` into ``dest`` (created); returns ``dest``.

    Build products and byte code of the checkout are left out, so the copy builds afresh.
    """
    dest.mkdir(parents=True, exist_ok=True)
    ignore = shutil.ignore_patterns('__pycache__', '*.pyc', '*.egg-info', 'build')
    for name in SOURCES:
        path = project_root / name
        if path.is_dir():
            shutil.copytree(path, dest / name, ignore=ignore)
        else:
            shutil.copy2(path, dest / name)
    return dest


def manifest_name(package_xml: Path) -> str | None:
    """The ``<name>`` of a package.xml (None if it has none)."""
    return ElementTree.parse(package_xml).getroot().findtext('name')
