"""Install test: a real ``pip install --prefix`` of the project, checked the way ros2cli works.

``ros2 run <package> <executable>`` finds the package prefix in the ament index
(``AMENT_PREFIX_PATH`` + ``share/ament_index/resource_index/packages/<package>``) and runs
``<prefix>/lib/<package>/<executable>`` if it is executable. ``pip install -e`` installs no
data_files, so this builds and installs a copy of the source tree into a temporary prefix
(``--ignore-installed``: without it pip would uninstall the venv's editable install first).
The installed executables and the ``uav-launch`` launcher are then run on loopback DDS.

The editable install of ``scripts/setup.sh`` is checked the same way: its registration step
(:mod:`launch_scripts.install_index`, cheap and idempotent) is run on this interpreter's venv
(``sys.prefix``), which must then hold what the regular install holds, and its
``lib/<package>/<executable>`` files must run.
"""

from __future__ import annotations

import ast
import os
import py_compile
import signal
import subprocess
import sys
import sysconfig
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from install_helpers import copy_sources, manifest_name

from launch_scripts.launcher import GRAPHS
from uav_predict.bag_convert import ConvertConfig, convert

pytestmark = pytest.mark.ros

TARGETS = {('uav_synth', 'generator'), ('uav_predict', 'predictor'),
           ('uav_predict', 'evaluator')}
PROCESS_TIMEOUT_S = 90.0


@pytest.fixture(scope='session')
def prefix(project_root: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The project installed by pip into a fresh prefix (from a copy of the source tree)."""
    root = tmp_path_factory.mktemp('install')
    src = copy_sources(project_root, root / 'src')
    target = root / 'prefix'
    subprocess.run([sys.executable, '-m', 'pip', 'install', '--quiet',
                    '--disable-pip-version-check', '--no-index', '--ignore-installed',
                    '--no-deps', '--no-build-isolation', '--prefix', str(target), str(src)],
                   check=True, timeout=300, capture_output=True)
    return target


def _site_packages(prefix: Path) -> str:
    return sysconfig.get_path('purelib', vars={'base': str(prefix), 'platbase': str(prefix)})


def _installed_env(prefix: Path, dds_env: dict[str, str]) -> dict[str, str]:
    """The loopback DDS env plus the prefix first on the ament index, PYTHONPATH and PATH."""
    env = dict(dds_env)
    env['AMENT_PREFIX_PATH'] = os.pathsep.join(
        p for p in (str(prefix), dds_env.get('AMENT_PREFIX_PATH', '')) if p)
    env['PYTHONPATH'] = _site_packages(prefix)
    env['PATH'] = os.pathsep.join([str(prefix / 'bin'), env.get('PATH', '')])
    return env


def test_ros2_run_resolution(prefix: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from ament_index_python.packages import get_package_prefix, get_packages_with_prefixes

    monkeypatch.setenv('AMENT_PREFIX_PATH', str(prefix))
    assert {'uav_synth', 'uav_predict'} <= set(get_packages_with_prefixes())
    for package, executable in sorted(TARGETS):
        found = Path(get_package_prefix(package))
        assert found == prefix
        path = found / 'lib' / package / executable
        assert path.is_file() and os.access(path, os.X_OK), path
        # the interpreter the package was installed with, not whatever python is on PATH
        first = path.read_text(encoding='utf-8').splitlines()[0]
        assert first == f'#!{sys.executable}' or (
            first == '#!/bin/sh' and sys.executable in path.read_text(encoding='utf-8'))
        assert manifest_name(found / 'share' / package / 'package.xml') == package
        for launch_file in ('synthetic.launch.py', 'evaluate_bag.launch.py'):
            assert (found / 'share' / package / 'launch' / launch_file).is_file()
        assert (found / 'share' / package / 'config' / 'evaluator.yaml').is_file()


def test_package_xml_has_no_ament_python_buildtool_depend(project_root: Path) -> None:
    text = (project_root / 'package.xml').read_text(encoding='utf-8')
    assert '<buildtool_depend>ament_python</buildtool_depend>' not in text


def _launch_nodes(path: Path) -> set[tuple[str, str, str]]:
    """(package, executable, name) of every ``Node(...)`` call in a launch file."""
    nodes = set()
    for call in ast.walk(ast.parse(path.read_text(encoding='utf-8'))):
        if isinstance(call, ast.Call) and getattr(call.func, 'id', None) == 'Node':
            kwargs = {k.arg: k.value for k in call.keywords}
            assert all(isinstance(kwargs.get(key), ast.Constant)
                       for key in ('package', 'executable', 'name')), ast.dump(call)
            nodes.add(tuple(kwargs[key].value for key in ('package', 'executable', 'name')))
    return nodes


def _launch_configs(path: Path) -> set[str]:
    """Parameter file names a launch file passes to its ``_config(...)`` helper."""
    return {arg.value for call in ast.walk(ast.parse(path.read_text(encoding='utf-8')))
            if isinstance(call, ast.Call) and getattr(call.func, 'id', None) == '_config'
            for arg in call.args if isinstance(arg, ast.Constant) and arg.value.endswith('.yaml')}


@pytest.mark.parametrize('graph', sorted(GRAPHS))
def test_launch_file_matches_launcher_and_install(graph: str, prefix: Path,
                                                  project_root: Path, tmp_path: Path) -> None:
    path = project_root / 'launch_scripts' / f'{graph}.launch.py'
    py_compile.compile(str(path), cfile=str(tmp_path / 'launch.pyc'), doraise=True)
    nodes = _launch_nodes(path)
    assert nodes == {(s.package, s.executable, s.name) for s in GRAPHS[graph]}
    for package, executable, _ in nodes:
        installed = prefix / 'lib' / package / executable
        assert installed.is_file() and os.access(installed, os.X_OK), installed
    configs = {s.config for s in GRAPHS[graph]}
    assert _launch_configs(path) == configs
    for spec in GRAPHS[graph]:
        assert (prefix / 'share' / spec.package / 'config' / spec.config).is_file(), spec


def _bag(tmp_path: Path, frames: int) -> Path:
    source = tmp_path / 'seq.txt'
    source.write_text(''.join(f'{50 + i},{60 + 2 * i},8,8\n' for i in range(frames)),
                      encoding='utf-8')
    bag = tmp_path / 'bag'
    convert(source, bag, ConvertConfig())
    return bag


def test_installed_executables_start_and_stop_on_sigint(
        prefix: Path, tmp_path: Path, dds_env: dict[str, str], ros_context: object,
        wait_for: Callable[..., bool]) -> None:
    _start_and_stop(prefix, _installed_env(prefix, dds_env), tmp_path, ros_context, wait_for)


def _start_and_stop(prefix: Path, env: dict[str, str], tmp_path: Path, ros_context: object,
                    wait_for: Callable[..., bool]) -> None:
    """Run every ``<prefix>/lib/<package>/<executable>`` until its node is on the graph,
    then SIGINT it: each must exit 0 without a traceback."""
    bag = _bag(tmp_path, 30)
    args = {
        # in a namespace of its own: on /uav/observation it would be a foreign publisher of
        # the evaluator's replayed topic, and the evaluator would end the run at once
        'generator': ['-p', 'namespace:=/generated'],
        'predictor': ['-p', 'use_model:=false'],
        # it waits for predictions on a topic nobody publishes, so it is still running when
        # the test stops it (the predictor above would otherwise answer the whole replay)
        'evaluator': ['-p', f'bag:={bag}', '-p', f'output_dir:={tmp_path / "out"}',
                      '-p', 'predictions_topic:=/nobody/prediction',
                      '-p', 'startup_timeout_s:=600.0'],
    }
    processes = {}
    for package, executable in sorted(TARGETS):
        argv = [str(prefix / 'lib' / package / executable), '--ros-args',
                '-r', '__node:=' + executable, *args[executable]]
        processes[executable] = subprocess.Popen(argv, env=env, stdout=subprocess.PIPE,
                                                 stderr=subprocess.STDOUT, text=True)
    try:
        helper = ros_context.node('install_probe')  # type: ignore[attr-defined]
        started = wait_for(lambda: set(processes) <= set(helper.get_node_names()), 60.0, 0.1)
        alive = {name: p.poll() is None for name, p in processes.items()}
    finally:
        for process in processes.values():
            if process.poll() is None:
                process.send_signal(signal.SIGINT)
        logs = {name: p.communicate(timeout=PROCESS_TIMEOUT_S)[0]
                for name, p in processes.items()}
    assert started, logs
    assert all(alive.values()), logs
    for name, process in processes.items():
        assert process.returncode == 0, f'{name}: {logs[name]}'
        assert 'Traceback' not in logs[name], logs[name]


def _predictor_params(tmp_path: Path) -> Path:
    path = tmp_path / 'predictor.yaml'
    path.write_text('predictor:\n  ros__parameters:\n    use_model: false\n'
                    '    publish_markers: false\n    publish_path: false\n', encoding='utf-8')
    return path


def test_launcher_runs_evaluate_bag_to_the_end(prefix: Path, tmp_path: Path,
                                               dds_env: dict[str, str]) -> None:
    env = _installed_env(prefix, dds_env)
    bag = _bag(tmp_path, 60)
    out = tmp_path / 'live'
    result = subprocess.run(
        [str(prefix / 'bin' / 'uav-launch'), 'evaluate_bag', f'bag:={bag}',
         f'evaluator.output_dir:={out}', 'evaluator.model:=kalman_cv',
         '--params-file', f'predictor={_predictor_params(tmp_path)}'],
        env=env, capture_output=True, text=True, timeout=PROCESS_TIMEOUT_S)
    log = result.stdout + result.stderr
    assert result.returncode == 0, log
    assert 'evaluator exited with code 0' in log
    assert (out / 'metrics.csv').read_text(encoding='utf-8').startswith('model,')
    assert 'Traceback' not in log


def test_launcher_stops_the_graph_on_sigterm(prefix: Path, tmp_path: Path,
                                             private_graph: Any,
                                             wait_for: Callable[..., bool]) -> None:
    env = _installed_env(prefix, private_graph.env)
    helper = private_graph.ros.node('launch_probe')
    bag = _bag(tmp_path, 200)  # 8 s of bag replayed at a quarter speed: still running
    launcher = subprocess.Popen(
        [str(prefix / 'bin' / 'uav-launch'), 'evaluate_bag', f'bag:={bag}',
         f'evaluator.output_dir:={tmp_path / "live"}', 'evaluator.rate:=0.25',
         '--params-file', f'predictor={_predictor_params(tmp_path)}'],
        env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        started = wait_for(lambda: {'predictor', 'evaluator'} <= set(helper.get_node_names()),
                           60.0, 0.1)
        launcher.send_signal(signal.SIGTERM)
        log, _ = launcher.communicate(timeout=PROCESS_TIMEOUT_S)
        assert started, log
        assert launcher.returncode == 0, log
        assert 'SIGTERM: stopping the graph' in log
        assert 'predictor exit code 0' in log and 'evaluator exit code 0' in log
        assert wait_for(lambda: not {'predictor', 'evaluator'} & set(helper.get_node_names()),
                        30.0, 0.1), helper.get_node_names()
        assert 'Traceback' not in log
    finally:
        if launcher.poll() is None:
            launcher.kill()


def test_launcher_rejects_unknown_package(tmp_path: Path) -> None:
    from launch_scripts.launcher import LaunchError, executable_path

    with pytest.raises(LaunchError, match=r'uav_predict.*not found in the ament index'):
        executable_path('uav_predict', 'predictor', {'AMENT_PREFIX_PATH': str(tmp_path)})


@pytest.mark.parametrize('registered', [True, False])
def test_launcher_evaluate_from_a_checkout(venv: Path, tmp_path: Path, dds_env: dict[str, str],
                                           registered: bool) -> None:
    """An editable install with no AMENT_PREFIX_PATH: registered by setup.sh, the launcher
    finds the venv's lib/<package>/<executable>; not registered (pip install -e alone,
    simulated by searching no prefix of its own), it runs the node modules."""
    env = {k: v for k, v in dds_env.items() if k != 'AMENT_PREFIX_PATH'}
    bag = _bag(tmp_path, 40)
    out = tmp_path / 'live'
    patch = '' if registered else 'launcher.own_prefixes = list; '
    result = subprocess.run(
        [sys.executable, '-c', 'import sys; import launch_scripts.launcher as launcher; '
         f'{patch}sys.exit(launcher.main(sys.argv[1:]))', 'evaluate', '--bag', str(bag),
         '--out', str(out), '--kalman', '--name', 'kalman_cv'],
        env=env, capture_output=True, text=True, timeout=PROCESS_TIMEOUT_S, cwd=tmp_path)
    log = result.stdout + result.stderr
    assert result.returncode == 0, log
    if registered:
        assert f'starting evaluator: {venv / "lib" / "uav_predict" / "evaluator"} ' in log
        assert f'--params-file {venv / "share" / "uav_predict" / "config"}' in log
        assert 'not installed' not in log
    else:
        assert 'not installed' in log and '-m uav_predict.ros.evaluator_node' in log
    assert 'loopback DDS' in log
    rows = (out / 'metrics.csv').read_text(encoding='utf-8').splitlines()
    assert rows[1].startswith('kalman_cv,all,8,')
    assert 'Traceback' not in log


@pytest.fixture(scope='session')
def venv() -> Path:
    """This interpreter's venv with the editable install registered (setup.sh's step)."""
    from launch_scripts.install_index import install

    prefix = Path(sys.prefix)
    install(prefix)
    return prefix


def _tree(prefix: Path) -> set[str]:
    """What an install put under ``prefix`` for the two ROS 2 packages (relative paths)."""
    paths = set()
    for package in ('uav_synth', 'uav_predict'):
        marker = prefix / 'share' / 'ament_index' / 'resource_index' / 'packages' / package
        if marker.is_file():
            paths.add(marker.relative_to(prefix).as_posix())
        for folder in (prefix / 'share' / package, prefix / 'lib' / package):
            paths |= {p.relative_to(prefix).as_posix() for p in folder.rglob('*')
                      if p.is_file() and '__pycache__' not in p.parts}  # pip byte-compiles
    return paths


def test_editable_install_is_in_the_ament_index(venv: Path,
                                                monkeypatch: pytest.MonkeyPatch) -> None:
    """After setup.sh (pip install -e + install_index), AMENT_PREFIX_PATH=.venv is enough
    for ament_index_python and for ros2 run's rule (prefix + lib/<package>/<executable>);
    running the registration again changes nothing."""
    from ament_index_python.packages import get_package_prefix, get_packages_with_prefixes

    from launch_scripts.install_index import install
    from launch_scripts.launcher import executable_path

    assert install(venv) == []  # idempotent
    monkeypatch.setenv('AMENT_PREFIX_PATH', str(venv))
    packages = get_packages_with_prefixes()
    assert packages['uav_synth'] == packages['uav_predict'] == str(venv)
    for package, executable in sorted(TARGETS):
        path = Path(get_package_prefix(package)) / 'lib' / package / executable
        assert path == executable_path(package, executable, {'AMENT_PREFIX_PATH': str(venv)})
        assert path.is_file() and os.access(path, os.X_OK), path
        assert path.read_text(encoding='utf-8').splitlines()[0] == f'#!{venv / "bin" / "python"}'
        share = venv / 'share' / package
        assert manifest_name(share / 'package.xml') == package
        assert (share / 'launch' / 'evaluate_bag.launch.py').is_file()
        assert (share / 'config' / 'evaluator.yaml').is_file()


def test_editable_install_holds_what_a_regular_install_does(venv: Path, prefix: Path) -> None:
    assert _tree(prefix) <= _tree(venv), sorted(_tree(prefix) - _tree(venv))


def test_setup_sh_registers_the_editable_install(project_root: Path) -> None:
    text = (project_root / 'scripts' / 'setup.sh').read_text(encoding='utf-8')
    install = text.index('-m launch_scripts.install_index')
    assert text.index(' -e .') < install


def test_venv_executables_start_and_stop_on_sigint(
        venv: Path, tmp_path: Path, dds_env: dict[str, str], ros_context: object,
        wait_for: Callable[..., bool]) -> None:
    """``<venv>/lib/uav_predict/predictor --ros-args -p use_model:=false`` and the others,
    as ros2 run starts them with AMENT_PREFIX_PATH=.venv."""
    env = {**dds_env, 'AMENT_PREFIX_PATH': str(venv)}
    _start_and_stop(venv, env, tmp_path, ros_context, wait_for)
