"""The colcon path: ``colcon build`` of a copy of this repository, as a ROS 2 user builds it.

colcon (``colcon-common-extensions`` from the package registry) is installed into a directory
of its own and put on ``PYTHONPATH`` of the colcon command only; it runs under this
interpreter (the project's .venv), because colcon runs ``setup.py`` with its own interpreter
and setup.py writes that one into the executables' shebangs: they must start an interpreter
that has rclpy. A separate venv's python would not do: the rclpy wheels find their shared
libraries from ``sys.prefix``. docs/INSTALL.md describes the same commands.

The repository is one colcon package (the name in ``package.xml``, ``uav_traj``) that installs
both ROS 2 packages ``uav_synth`` and ``uav_predict`` into the ament index of its prefix.
Checked: the build is clean (exit 0, no warning), ``share/<package>/package.xml`` names its
package, the console scripts are on PATH after ``source install/setup.bash``, and ros2 run's
resolution from that environment starts the generator out of ``install/`` on loopback DDS.
A registry that cannot be reached fails this test; it is never skipped.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import pytest
from install_helpers import copy_sources, manifest_name

pytestmark = [pytest.mark.ros, pytest.mark.slow]

COLCON_PACKAGE = 'uav_traj'
ROS_PACKAGES = ('uav_synth', 'uav_predict')
CONSOLE_SCRIPTS = ('uav-synth', 'uav-predict', 'uav-launch')
#: A warning line: colcon's logger ('WARNING:colcon...'), distutils ('warning: build_py'),
#: ROS ('[WARN]') and Python's categories ('SetuptoolsDeprecationWarning'); not a file name.
WARNING = re.compile(r'\b(?i:warn|warning)\s*[:\]]|\w+Warning\b')
PIP_TIMEOUT_S = 300.0
BUILD_TIMEOUT_S = 300.0
PROCESS_TIMEOUT_S = 60.0


@dataclass(frozen=True)
class Workspace:
    """A colcon workspace holding a copy of the repository in ``src/uav_traj``."""

    root: Path
    colcon_env: dict[str, str]
    build: subprocess.CompletedProcess[str]

    def colcon(self, *args: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run([sys.executable, '-c', _COLCON_MAIN, *args], cwd=self.root,
                              env=self.colcon_env, capture_output=True, text=True,
                              timeout=BUILD_TIMEOUT_S)

    def sourced(self, base: dict[str, str], command: str) -> subprocess.CompletedProcess[str]:
        """``command`` in bash after ``source install/setup.bash``, from ``base``."""
        return subprocess.run(['bash', '-c', f'source install/setup.bash && {command}'],
                              cwd=self.root, env=base, capture_output=True, text=True,
                              timeout=PROCESS_TIMEOUT_S)


#: colcon's entry point, run by this interpreter (its ``bin/colcon`` would name the same one).
_COLCON_MAIN = 'import sys; from colcon_core.command import main; sys.exit(main())'


def _without_colcon(env: dict[str, str]) -> dict[str, str]:
    """``env`` as a user's shell has it: no PYTHONPATH (the colcon directory is not on it)."""
    return {k: v for k, v in env.items() if k != 'PYTHONPATH'}


@pytest.fixture(scope='module')
def workspace(project_root: Path, tmp_path_factory: pytest.TempPathFactory) -> Workspace:
    root = tmp_path_factory.mktemp('colcon')
    colcon_dir = root / 'colcon'
    pip = subprocess.run(
        [sys.executable, '-m', 'pip', 'install', '--quiet', '--disable-pip-version-check',
         '--target', str(colcon_dir), 'colcon-common-extensions'],
        capture_output=True, text=True, timeout=PIP_TIMEOUT_S)
    if pip.returncode:
        pytest.fail('pip could not install colcon-common-extensions from the package registry '
                    f'(exit {pip.returncode}):\n{pip.stdout}\n{pip.stderr}')
    ws = root / 'ws'
    copy_sources(project_root, ws / 'src' / COLCON_PACKAGE)
    env = _without_colcon(dict(os.environ))
    for name in ('AMENT_PREFIX_PATH', 'COLCON_PREFIX_PATH', 'PYTHONDONTWRITEBYTECODE'):
        # a build of its own (no underlay); byte code as in a user's shell, where setuptools
        # does not warn 'byte-compiling is disabled'
        env.pop(name, None)
    env['PYTHONPATH'] = str(colcon_dir)
    build = subprocess.run(
        [sys.executable, '-c', _COLCON_MAIN, 'build', '--event-handlers', 'console_direct+'],
        cwd=ws, env=env, capture_output=True, text=True, timeout=BUILD_TIMEOUT_S)
    return Workspace(ws, env, build)


def test_colcon_lists_one_package_that_installs_both(workspace: Workspace) -> None:
    result = workspace.colcon('list')
    assert result.returncode == 0, result.stdout + result.stderr
    assert result.stdout.split() == [COLCON_PACKAGE, f'src/{COLCON_PACKAGE}',
                                     '(ros.ament_python)'], result.stdout
    index = (workspace.root / 'install' / COLCON_PACKAGE / 'share' / 'ament_index'
             / 'resource_index' / 'packages')
    assert {*ROS_PACKAGES, COLCON_PACKAGE} <= {p.name for p in index.iterdir()}


def test_colcon_build_is_clean(workspace: Workspace) -> None:
    build = workspace.build
    log = f'--- stdout\n{build.stdout}\n--- stderr\n{build.stderr}'
    assert build.returncode == 0, log
    assert f'Finished <<< {COLCON_PACKAGE}' in build.stdout, log
    assert 'stderr output' not in build.stdout, log  # colcon's summary of a noisy package
    assert build.stderr.strip() == '', log
    assert [line for line in log.splitlines() if WARNING.search(line)] == [], log


def test_installed_manifests_name_their_packages(workspace: Workspace) -> None:
    share = workspace.root / 'install' / COLCON_PACKAGE / 'share'
    for package in (*ROS_PACKAGES, COLCON_PACKAGE):
        assert manifest_name(share / package / 'package.xml') == package
    assert (share / 'uav_synth' / 'config' / 'uav_traj.rviz').is_file()


def test_console_scripts_are_on_path_after_sourcing(workspace: Workspace) -> None:
    bin_dir = workspace.root / 'install' / COLCON_PACKAGE / 'bin'
    for script in CONSOLE_SCRIPTS:
        result = workspace.sourced(_without_colcon(dict(os.environ)),
                                   f'command -v {script} && {script} --help')
        assert result.returncode == 0, result.stdout + result.stderr
        assert result.stdout.splitlines()[0] == str(bin_dir / script), result.stdout
        assert 'usage:' in result.stdout, result.stdout


def _sourced_env(workspace: Workspace, base: dict[str, str]) -> dict[str, str]:
    """The environment ``source install/setup.bash`` gives a shell started from ``base``."""
    result = workspace.sourced(base, 'env -0')
    assert result.returncode == 0, result.stderr
    return dict(item.split('=', 1) for item in result.stdout.split('\0') if '=' in item)


def test_generator_runs_from_install_and_stops_on_sigint(
        workspace: Workspace, dds_env: dict[str, str], ros_context: object,
        wait_for: Callable[..., bool]) -> None:
    from geometry_msgs.msg import PointStamped

    from launch_scripts.launcher import executable_path

    env = _sourced_env(workspace, _without_colcon(dds_env))
    prefix = workspace.root / 'install' / COLCON_PACKAGE
    # ros2 run's rule on the sourced environment: the install, not .venv's editable install
    generator = executable_path('uav_synth', 'generator', env)
    assert generator == prefix / 'lib' / 'uav_synth' / 'generator'
    assert generator.read_text(encoding='utf-8').startswith(f'#!{sys.executable}\n')
    # (from the workspace: ``python -c`` puts its working directory, a checkout, on sys.path)
    where = subprocess.run([sys.executable, '-c', 'import uav_synth; print(uav_synth.__file__)'],
                           cwd=workspace.root, env=env, capture_output=True, text=True,
                           timeout=PROCESS_TIMEOUT_S)
    assert Path(where.stdout.strip()).is_relative_to(prefix), where.stdout + where.stderr
    for name in ('ROS_DOMAIN_ID', 'ROS_AUTOMATIC_DISCOVERY_RANGE',
                 'FASTRTPS_DEFAULT_PROFILES_FILE'):
        assert env[name] == dds_env[name], name  # loopback only, the session's domain

    received: list[PointStamped] = []
    probe = ros_context.node('colcon_probe')  # type: ignore[attr-defined]
    probe.create_subscription(PointStamped, '/uav/observation', received.append, 50)
    process = subprocess.Popen([str(generator), '--ros-args', '-p', 'speedup:=4.0'],
                               cwd=workspace.root, env=env, stdout=subprocess.PIPE,
                               stderr=subprocess.STDOUT, text=True)
    try:
        published = wait_for(lambda: len(received) >= 3, 60.0, 0.05)
        alive = process.poll() is None
    finally:
        if process.poll() is None:
            process.send_signal(signal.SIGINT)
        log = process.communicate(timeout=PROCESS_TIMEOUT_S)[0]
    assert published and alive, log
    assert process.returncode == 0, log
    assert 'publishing 1 target(s)' in log, log
    assert 'Traceback' not in log, log
