"""Install uav-traj: the uav_common, uav_synth and uav_predict Python packages and their ROS 2
entry points.

One distribution serves two ROS 2 package names: both are registered in the ament index and
every ``ros2 run`` target is installed as ``lib/<package>/<executable>`` through data_files,
because ``pip install .`` ignores setup.cfg's script dir. ``share/<package>/package.xml`` is the
top-level manifest with ``<name>`` set to ``<package>`` at install time. The manifest's own name,
``uav_traj`` (the one colcon and rosdep see), is registered as well, with its package.xml
unchanged, so that colcon-ros finds both installed explicitly and warns about neither.
"""

import re
import sys
from distutils.command.install_data import install_data
from pathlib import Path

from setuptools import find_packages, setup

ROOT = Path(__file__).parent
ROS_PACKAGES = ('uav_synth', 'uav_predict')
#: The name in the top-level package.xml: the one package colcon builds from this tree.
MANIFEST_PACKAGE = 'uav_traj'
#: Installed next to the launch files' parameter files in share/<package>/config/.
CONFIG_PATTERNS = ('*.yaml', '*.xml', '*.rviz')


def _files(folder: str, pattern: str = '*') -> list[str]:
    return sorted(str(p) for p in (ROOT / folder).glob(pattern) if p.is_file())


def _data_files() -> list[tuple[str, list[str]]]:
    files: list[tuple[str, list[str]]] = []
    for package in ROS_PACKAGES:
        files.append(('share/ament_index/resource_index/packages', [f'resource/{package}']))
        files.append((f'share/{package}', ['package.xml']))  # renamed by InstallRosExecutables
        files.append((f'share/{package}/launch', _files('launch_scripts', '*.launch.py')))
        files.append((f'share/{package}/config',
                      [f for pattern in CONFIG_PATTERNS for f in _files('config', pattern)]))
        executables = _files(f'ros_executables/{package}')
        if executables:
            files.append((f'lib/{package}', executables))
    # Last: colcon-ros reads data_files as a {source: destination} dict (the last destination
    # of a source wins) and warns unless package.xml maps to share/<manifest name>/.
    files.append(('share/ament_index/resource_index/packages', [f'resource/{MANIFEST_PACKAGE}']))
    files.append((f'share/{MANIFEST_PACKAGE}', ['package.xml']))
    return [(target, [str(Path(f).relative_to(ROOT)) if Path(f).is_absolute() else f
                      for f in sources]) for target, sources in files if sources]


def package_manifest(text: str, package: str) -> str:
    """The package.xml ``text`` with its (first) ``<name>`` element set to ``package``."""
    renamed, count = re.subn(r'<name>[^<]*</name>', f'<name>{package}</name>', text, count=1)
    if not count:
        raise ValueError('package.xml has no <name> element')
    return renamed


class InstallRosExecutables(install_data):
    """install_data that points the lib/<package>/ executables at the installing interpreter
    and names each share/<package>/package.xml after its package.

    data_files are copied verbatim (only ``scripts`` get their shebang rewritten), so a
    ``#!/usr/bin/env python3`` would run whatever python is first on PATH, which may lack the
    packages. Like setuptools' build_scripts, this writes ``sys.executable`` (the interpreter
    pip or colcon installs with) into the shebang; long or spaced paths get an sh ``exec``
    trampoline because the kernel truncates shebang lines.
    """

    def run(self) -> None:
        super().run()
        for output in self.get_outputs():
            path = Path(output)
            if path.parent.name not in ROS_PACKAGES or path.is_symlink():
                continue  # a symlink (colcon --symlink-install) points into the source tree
            if path.name == 'package.xml' and path.parent.parent.name == 'share':
                text = path.read_text(encoding='utf-8')
                path.write_text(package_manifest(text, path.parent.name), encoding='utf-8')
                continue
            if path.parent.parent.name != 'lib':
                continue
            text = path.read_text(encoding='utf-8')
            if not text.startswith('#!'):
                continue
            body = text.split('\n', 1)[1]
            python = sys.executable
            if len(python) < 120 and ' ' not in python:
                head = f'#!{python}\n'
            else:
                head = f"#!/bin/sh\n'''exec' \"{python}\" \"$0\" \"$@\"\n' '''\n"
            path.write_text(head + body, encoding='utf-8')  # in place: keeps the exec bit


setup(
    name='uav_traj',
    version='0.1.0',
    description='Synthetic UAV trajectories and online UAV motion prediction in image space',
    packages=find_packages(include=['uav_common', 'uav_common.*', 'uav_synth', 'uav_synth.*',
                                    'uav_predict', 'uav_predict.*',
                                    'launch_scripts']),
    package_data={
        'uav_common': ['py.typed'],
        'uav_synth': ['py.typed'],
        'uav_predict': ['py.typed', 'models/*/*', 'models/*/*/*'],
    },
    data_files=_data_files(),
    cmdclass={'install_data': InstallRosExecutables},
    python_requires='>=3.11',
    install_requires=['numpy', 'scipy', 'qpsolvers', 'torch', 'filterpy', 'rosbags', 'pyyaml',
                      'matplotlib', 'tqdm'],
    zip_safe=False,
    maintainer='uav-traj team',
    license='MIT',
    entry_points={
        'console_scripts': [
            'uav-synth = uav_synth.cli:main',
            'uav-predict = uav_predict.cli:main',
            'uav-launch = launch_scripts.launcher:main',
        ],
    },
)
