"""``uav-launch``: run the project's node graphs without ros2cli / launch_ros.

The same graphs as ``synthetic.launch.py`` and ``evaluate_bag.launch.py`` (kept equal by
test/ros/test_install.py), each node started the way ``ros2 run`` finds it (ament index
prefix, ``lib/<package>/<executable>``, ``--params-file share/<package>/config/<node>.yaml``);
a package found nowhere runs as ``python -m <module>`` from the source tree, and one info line
says so. ``name:=value`` sets a parameter on every node, ``node.name:=value`` on one.

Ctrl-C or SIGTERM gives every node SIGINT, then SIGTERM and SIGKILL after grace periods; when
a node marked ``ends_graph`` exits (the evaluator), the others are stopped and its exit code
is the launcher's. ``--loopback`` keeps DDS on this machine (and a random ``ROS_DOMAIN_ID``
unless one is exported); ``uav-launch evaluate`` is on loopback unless ``--no-loopback`` and
loads the model up front (a bad ``--model`` is one error line, exit code 2). Lookup order and
install layouts: docs/INSTALL.md ("uav-launch").

Usage::

    uav-launch evaluate --bag bags/anti_uav410_val_sample --out out/live [--overwrite]
    uav-launch evaluate_bag bag:=bags/anti_uav410_val_sample evaluator.output_dir:=out/live
    uav-launch synthetic --loopback
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

from launch_scripts.process_graph import StopRequestedError, run_graph

LOG = logging.getLogger(__name__)


class LaunchError(RuntimeError):
    """A graph that cannot be started (unknown graph, package or executable, bad argument)."""


@dataclass(frozen=True)
class NodeSpec:
    """One node of a graph.

    Attributes:
        package: ROS 2 package name (ament index).
        executable: File in ``lib/<package>/``.
        name: Node name (also the top-level key of its parameter YAML).
        config: Parameter file in ``share/<package>/config/``.
        module: The Python module the executable runs (``python -m`` fallback).
        ends_graph: When this node exits, stop the whole graph.
        pid_parameters: ``(parameter, node name)`` pairs: this node gets the process id of
            that earlier node of the graph as ``parameter`` (the evaluator checks that its
            predictor is the process that was started).
    """

    package: str
    executable: str
    name: str
    config: str
    module: str
    ends_graph: bool = False
    pid_parameters: tuple[tuple[str, str], ...] = ()


GRAPHS: dict[str, tuple[NodeSpec, ...]] = {
    'synthetic': (
        NodeSpec('uav_synth', 'generator', 'generator', 'generator.yaml',
                 'uav_synth.ros.generator_node'),
        NodeSpec('uav_predict', 'predictor', 'predictor', 'predictor.yaml',
                 'uav_predict.ros.predictor_node'),
    ),
    'evaluate_bag': (
        NodeSpec('uav_predict', 'predictor', 'predictor', 'predictor.yaml',
                 'uav_predict.ros.predictor_node'),
        NodeSpec('uav_predict', 'evaluator', 'evaluator', 'evaluator.yaml',
                 'uav_predict.ros.evaluator_node', ends_graph=True,
                 pid_parameters=(('predictor_pid', 'predictor'),)),
    ),
}
#: The source tree's parameter files (used when the packages are not in the ament index).
SOURCE_CONFIG = Path(__file__).resolve().parents[1] / 'config'


def package_prefix(package: str, env: Mapping[str, str] | None = None) -> Path:
    """The install prefix of ``package``: first ``AMENT_PREFIX_PATH`` entry that registers it.

    Same rule as ``ament_index_python.get_package_prefix`` (which ros2cli uses), written out
    so it honours ``env`` rather than this process's environment.

    Raises:
        LaunchError: If no prefix registers the package.
    """
    env = os.environ if env is None else env
    prefixes = [p for p in env.get('AMENT_PREFIX_PATH', '').split(os.pathsep) if p]
    for prefix in prefixes:
        marker = Path(prefix) / 'share' / 'ament_index' / 'resource_index' / 'packages' / package
        if marker.is_file():
            return Path(prefix)
    msg = (f'package {package!r} not found in the ament index (AMENT_PREFIX_PATH='
           f'{os.pathsep.join(prefixes) or "<unset>"}); install the project with colcon or '
           '`pip install --prefix` and put that prefix on AMENT_PREFIX_PATH')
    raise LaunchError(msg)


def executable_path(package: str, executable: str, env: Mapping[str, str] | None = None) -> Path:
    """``<prefix>/lib/<package>/<executable>``, as ``ros2 run`` resolves it.

    Raises:
        LaunchError: If the package is unknown, or the file is missing or not executable.
    """
    path = package_prefix(package, env) / 'lib' / package / executable
    if not path.is_file() or not os.access(path, os.X_OK):
        msg = f'no executable {executable!r} in package {package!r} (looked for {path})'
        raise LaunchError(msg)
    return path


def config_path(package: str, name: str, env: Mapping[str, str] | None = None) -> Path:
    """``<prefix>/share/<package>/config/<name>``.

    Raises:
        LaunchError: If the file is missing.
    """
    path = package_prefix(package, env) / 'share' / package / 'config' / name
    if not path.is_file():
        msg = f'parameter file {path} of package {package!r} not found'
        raise LaunchError(msg)
    return path


def parse_overrides(arguments: Sequence[str], graph: Sequence[NodeSpec]
                    ) -> dict[str, list[str]]:
    """``name:=value`` / ``node.name:=value`` arguments as ``-p`` lists per node name (``name``
    may be nested: ``node.camera.motion.mode:=static``).

    Raises:
        LaunchError: On an argument without ``:=`` or naming a node not in the graph.
    """
    names = [n.name for n in graph]
    overrides: dict[str, list[str]] = {n: [] for n in names}
    for argument in arguments:
        key, sep, value = argument.partition(':=')
        if not sep or not key:
            msg = f'launch argument {argument!r} is not name:=value'
            raise LaunchError(msg)
        # The node is the first word: ``generator.camera.motion.mode`` is the generator's
        # nested parameter ``camera.motion.mode``.
        node, dot, param = key.partition('.')
        if dot and node in overrides:
            overrides[node].append(f'{param}:={value}')
        elif dot and node:
            msg = f'launch argument {argument!r}: no node {node!r} in this graph ({names})'
            raise LaunchError(msg)
        else:
            for name in names:
                overrides[name].append(f'{key}:={value}')
    return overrides


def own_prefixes() -> list[str]:
    """Prefixes searched after ``AMENT_PREFIX_PATH``: this interpreter's (the venv)."""
    return [sys.prefix]


def with_own_prefix(env: Mapping[str, str] | None = None) -> dict[str, str]:
    """``env`` (default ``os.environ``) with :func:`own_prefixes` appended to
    ``AMENT_PREFIX_PATH`` where missing."""
    env = dict(os.environ if env is None else env)
    prefixes = [p for p in env.get('AMENT_PREFIX_PATH', '').split(os.pathsep) if p]
    prefixes += [p for p in own_prefixes() if p not in prefixes]
    env['AMENT_PREFIX_PATH'] = os.pathsep.join(prefixes)
    return env


def command(spec: NodeSpec, overrides: Sequence[str], env: Mapping[str, str] | None = None,
            params_file: Path | None = None) -> list[str]:
    """The argv that starts one node.

    Installed packages (colcon, ``pip install --prefix``, an editable install registered by
    ``scripts/setup.sh``) run as ``ros2 run`` would, found on ``AMENT_PREFIX_PATH`` and then
    in this interpreter's prefix. A package found in neither (``pip install -e`` alone
    installs no data_files) runs its module with this interpreter and the source tree's
    ``config/``, so a checkout works too.
    """
    try:
        search = with_own_prefix(env)
        start = [str(executable_path(spec.package, spec.executable, search))]
        default_params = config_path(spec.package, spec.config, search)
    except LaunchError as exc:
        source_params = SOURCE_CONFIG / spec.config
        if not source_params.is_file():
            raise
        LOG.debug('%s/%s: %s; running %s -m %s', spec.package, spec.executable, exc,
                  sys.executable, spec.module)
        start = [sys.executable, '-m', spec.module]
        default_params = source_params
    argv = [*start, '--ros-args', '-r', f'__node:={spec.name}',
            '--params-file', str(params_file or default_params)]
    for override in overrides:
        argv += ['-p', override]
    return argv


def launch(graph_name: str, arguments: Sequence[str] = (), *,
           env: Mapping[str, str] | None = None, grace_s: float = 10.0,
           params_files: Mapping[str, Path] | None = None) -> int:
    """Start a graph, wait until a graph-ending node exits or a signal arrives, stop it.

    Returns:
        The exit code of the node that ended the graph, else 0 if every node stopped cleanly
        on request, else 1.

    Raises:
        LaunchError: On an unknown graph, package, executable, parameter file or argument.
    """
    if graph_name not in GRAPHS:
        msg = f'unknown graph {graph_name!r} (known: {", ".join(GRAPHS)})'
        raise LaunchError(msg)
    env = dict(os.environ if env is None else env)
    specs = GRAPHS[graph_name]
    overrides = parse_overrides(arguments, specs)
    params_files = params_files or {}
    unknown = sorted(set(params_files) - {s.name for s in specs})
    if unknown:
        msg = f'--params-file for node(s) {unknown} not in graph {graph_name!r}'
        raise LaunchError(msg)
    argvs = [command(s, overrides[s.name], env, params_files.get(s.name)) for s in specs]
    from_source = [s.package for s, argv in zip(specs, argvs, strict=True)
                   if argv[:2] == [sys.executable, '-m']]
    if from_source:
        LOG.info('%s not installed in the ament index: running the source tree (python -m)',
                 ', '.join(dict.fromkeys(from_source)))
    if len(from_source) < len(specs):
        env = with_own_prefix(env)  # the nodes find their share/ files like ros2 run's do
    ended, codes = run_graph(specs, argvs, env, grace_s)
    for name, code in codes.items():
        LOG.info('%s exit code %d', name, code)
    if ended is not None and ended[0].ends_graph:
        return ended[1]
    return 0 if all(code == 0 for code in codes.values()) else 1


def evaluate_main(argv: Sequence[str]) -> int:
    """``uav-launch evaluate --bag BAG --out DIR [--model DIR]``: the evaluate_bag graph.

    DDS stays on this machine unless ``--no-loopback``: a bag evaluation has no reason to
    discover anything beyond localhost. ``--out`` is checked before any node starts (a
    non-empty folder needs ``--overwrite``, see the evaluator node).
    """
    parser = argparse.ArgumentParser(
        prog='uav-launch evaluate',
        description='replay a bag through the live predictor and score it (metrics.csv/.md)')
    parser.add_argument('--bag', type=Path, required=True, help='rosbag2 folder or .mcap file')
    parser.add_argument('--out', type=Path, required=True,
                        help='folder for the metrics (a new or empty folder, or see --overwrite)')
    parser.add_argument('--overwrite', action='store_true',
                        help="replace --out if it holds an earlier evaluation's output (all of "
                             'it); anything else in it is refused')
    parser.add_argument('--model', default=None,
                        help="predictor model folder (default: the predictor's own default)")
    parser.add_argument('--kalman', action='store_true',
                        help='no model: the Kalman filter predicts every track')
    parser.add_argument('--name', default=None,
                        help='model column of metrics.csv (default: kalman_cv with --kalman, '
                             'else rnn_mdn, as in uav-predict evaluate)')
    parser.add_argument('--no-loopback', action='store_true',
                        help="use the environment's DDS settings as they are")
    parser.add_argument('arguments', nargs='*', metavar='name:=value',
                        help='further parameters, as for the graphs')
    args = parser.parse_intermixed_args(argv)
    from uav_common.errors import UavTrajError
    from uav_predict.evaluation import check_evaluation_output

    try:
        check_evaluation_output(args.out, overwrite=args.overwrite)
    except UavTrajError as exc:
        print(f'uav-launch evaluate: error: {exc}', file=sys.stderr)
        return 2
    expected = 'kalman_cv'
    if not args.kalman:
        try:
            expected = check_model(args.model)
        except LaunchError as exc:
            print(f'uav-launch evaluate: error: {exc}', file=sys.stderr)
            return 2
    name = args.name or expected
    arguments = [f'evaluator.bag:={args.bag.resolve()}',
                 f'evaluator.output_dir:={args.out.resolve()}', f'evaluator.model:={name}',
                 f'evaluator.expected_model:={expected}']
    if args.model:
        arguments.append(f'predictor.model_dir:={Path(args.model).resolve()}')
    arguments += _detection_arguments(args.bag, args.arguments)
    if args.kalman:
        arguments.append('predictor.use_model:=false')
    if args.overwrite:
        arguments.append('evaluator.overwrite:=true')
    return _run(['evaluate_bag', *arguments, *args.arguments]
                + ([] if args.no_loopback else ['--loopback']))


def _detection_arguments(bag: Path, extra: Sequence[str]) -> list[str]:
    """``predictor.detection_topics:=[<topic>]`` for a bag of detection clouds (the
    multi-target form), so the predictor reads what the evaluator replays; none otherwise
    (or when the bag cannot be read: the evaluator then says why)."""
    from uav_common.bag_reader import replay_topic
    from uav_common.errors import BagError

    topic = next((a.split(':=', 1)[1] for a in extra if a.startswith('evaluator.topic:=')), '')
    try:
        name, multi_target = replay_topic(bag, topic)
    except BagError:
        return []
    return [f"predictor.detection_topics:=['{name}']"] if multi_target else []


def check_model(model: str | Path | None) -> str:
    """Load ``model`` (default: the shipped default model) as the predictor will, and
    return the name the predictor will report for it (``rnn_mdn``).

    Raises:
        LaunchError: In one line, if there is no model or it cannot be loaded.
    """
    from uav_predict.predictors.registry import default_model_dir

    folder = Path(model) if model else default_model_dir()
    if folder is None:
        msg = 'no --model given and no default model is shipped: pass --model DIR or --kalman'
        raise LaunchError(msg)
    try:
        from uav_predict.predictors.rnn_mdn import load_predictor

        return str(load_predictor(folder, num_threads=1).name)
    except Exception as exc:  # any reason the predictor would fall back
        text = ' '.join(str(exc).split())
        msg = (f'cannot load model {folder}: {type(exc).__name__}: {text} (--kalman '
               'evaluates the Kalman filter)')
        raise LaunchError(msg) from None


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``uav-launch`` console script."""
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        if argv[:1] == ['evaluate']:
            logging.basicConfig(level=logging.INFO, format='[uav-launch] %(message)s')
            return evaluate_main(argv[1:])
        return _run(argv)
    except (KeyboardInterrupt, StopRequestedError):  # before any node is started
        print('uav-launch: interrupted before the graph started', file=sys.stderr)
        return 130


def _run(argv: Sequence[str]) -> int:
    parser = argparse.ArgumentParser(
        prog='uav-launch', description=__doc__.split('\n\n')[0],
        epilog='uav-launch evaluate --help: the evaluate_bag graph with plain options')
    parser.add_argument('graph', choices=sorted(GRAPHS), help='which node graph to run')
    parser.add_argument('arguments', nargs='*', metavar='name:=value',
                        help='parameter for every node, or node.name:=value for one')
    parser.add_argument('--params-file', action='append', default=[], metavar='NODE=YAML',
                        help="replace a node's installed parameter file")
    parser.add_argument('--loopback', action='store_true',
                        help='keep DDS on this machine (localhost discovery, loopback profile; '
                             'ROS_DOMAIN_ID as exported, else a random one)')
    parser.add_argument('--grace', type=float, default=10.0,
                        help='seconds a node gets to stop on SIGINT before SIGTERM')
    parser.add_argument('-v', '--verbose', action='store_true', help='debug logging')
    args = parser.parse_intermixed_args(argv)  # options before or after name:=value
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO,
                        format='[uav-launch] %(message)s')
    try:
        params_files = {}
        for item in args.params_file:
            node, sep, path = item.partition('=')
            if not sep:
                msg = f'--params-file {item!r} is not NODE=YAML'
                raise LaunchError(msg)
            params_files[node] = Path(path)
        env = None
        if args.loopback:
            from uav_common.dds_env import DdsEnvError, loopback_dds_env, user_domain_id

            try:
                kept = user_domain_id() is not None
                env = loopback_dds_env(keep_domain_id=True)
            except DdsEnvError as exc:
                raise LaunchError(str(exc)) from None
            origin = 'from the environment' if kept else 'random'
            print(f'uav-launch: loopback DDS, ROS_DOMAIN_ID={env["ROS_DOMAIN_ID"]} ({origin})',
                  flush=True)
        return launch(args.graph, args.arguments, env=env, grace_s=args.grace,
                      params_files=params_files)
    except LaunchError as exc:
        print(f'uav-launch: error: {exc}', file=sys.stderr)
        return 2


if __name__ == '__main__':
    sys.exit(main())
