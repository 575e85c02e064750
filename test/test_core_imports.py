"""The cores import neither argparse nor matplotlib nor rclpy, and the packages are layered.

Command lines live in ``*/commands/``, ``uav_predict/analysis/cli/`` and the three ``cli.py``
dispatchers, ROS in ``*/ros/``, figures in the figure modules below; every other module of
``uav_synth`` and ``uav_predict`` is a core. ``uav_synth.flight.report`` is a core: it draws
its figure with matplotlib imported inside the drawing function.

argparse is checked in the source, not in ``sys.modules``: numpy (``numpy.testing``,
``numpy.f2py``) and torch import it themselves, so any core that uses them would load it.

Layers, checked on every module's import statements (function-level ones included):
``uav_common`` at the bottom imports neither package above it; ``uav_synth`` imports nothing of
``uav_predict``; ``uav_predict`` imports ``uav_synth`` in one module only,
:data:`SYNTHETIC_DATASET_READER`, which reads the synthetic dataset format. Everything else
the two share (ROS parameters, stamps, processes, the DDS environment, sensors) is
``uav_common``'s.
"""

from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

PACKAGES = ('uav_common', 'uav_synth', 'uav_predict')
#: Modules whose purpose is to draw (matplotlib at module level is theirs to import).
FIGURE_MODULES = frozenset({'uav_synth.plotting', 'uav_predict.evaluation_figures',
                            'uav_predict.analysis.plots'})
#: Subpackages that are not cores: ROS nodes and command lines.
NON_CORE_PACKAGES = ('ros', 'commands', 'analysis.cli')
DISPATCHERS = frozenset({'uav_common.cli', 'uav_synth.cli', 'uav_predict.cli'})
#: Loaded by no core, checked after importing each one.
FORBIDDEN = ('matplotlib', 'rclpy')
TIMEOUT_S = 120
#: The one module of uav_predict that imports uav_synth: the synthetic dataset format is
#: uav_synth's to define and uav_predict's to read.
SYNTHETIC_DATASET_READER = 'uav_predict.data.synthetic'

# Imports the modules one by one and names, for each forbidden package, the first module
# after whose import it was loaded (or the first module that failed to import).
# argv: the forbidden packages, comma-separated, then the modules.
_PROBE = """
import importlib, json, sys, traceback
forbidden = sys.argv[1].split(',')
first = {}
for name in sys.argv[2:]:
    try:
        importlib.import_module(name)
    except Exception:
        first.setdefault('<import error>', name + ': ' + traceback.format_exc(limit=3))
        continue
    for package in forbidden:
        if package in sys.modules:
            first.setdefault(package, name)
print(json.dumps(first))
"""


def _module_name(root: Path, path: Path) -> str:
    parts = path.relative_to(root).with_suffix('').parts
    return '.'.join(parts[:-1] if parts[-1] == '__init__' else parts)


def core_modules(root: Path) -> dict[str, Path]:
    """``module name -> file`` of every core module of the project's packages."""
    modules = {}
    for package in PACKAGES:
        for path in sorted((root / package).rglob('*.py')):
            name = _module_name(root, path)
            inner = name.split('.', 1)[1] if '.' in name else ''
            if any(inner == sub or inner.startswith(f'{sub}.') for sub in NON_CORE_PACKAGES):
                continue
            if name in DISPATCHERS or name in FIGURE_MODULES:
                continue
            modules[name] = path
    return modules


def _imports(path: Path) -> list[tuple[str, int]]:
    """``(module, line)`` of every absolute import statement in the file (``import a.b`` and
    ``from a.b import c`` both give ``a.b``)."""
    found = []
    for node in ast.walk(ast.parse(path.read_text(encoding='utf-8'), filename=str(path))):
        if isinstance(node, ast.Import):
            found.extend((alias.name, node.lineno) for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            found.append((node.module, node.lineno))
    return found


def test_the_core_list_is_plausible(project_root: Path) -> None:
    modules = core_modules(project_root)
    # uav_common.dds_env among them: it must run before the middleware loads
    for expected in ('uav_common.bags', 'uav_common.bag_reader', 'uav_common.configuration',
                     'uav_common.files', 'uav_common.output_checks',
                     'uav_common.dds_env', 'uav_common.processes', 'uav_common.sensors',
                     'uav_synth.pipeline.run', 'uav_synth.pipeline.batch',
                     'uav_synth.pipeline.checks', 'uav_synth.mst.qp',
                     'uav_synth.mst.planning', 'uav_synth.flight.report',
                     'uav_predict.training', 'uav_predict.training.config',
                     'uav_predict.training.loop', 'uav_predict.training.record',
                     'uav_predict.training.resume', 'uav_predict.training.ensemble',
                     'uav_predict.data.annotations', 'uav_predict.data.windows',
                     'uav_predict.data.augment', 'uav_predict.data.synthetic',
                     'uav_predict.ensemble_network', 'uav_predict.evaluation',
                     'uav_predict.analysis.diversity', 'uav_predict.self_scoring',
                     'uav_predict.self_scoring.config', 'uav_predict.self_scoring.online',
                     'uav_predict.self_scoring.offline', 'uav_predict.self_scoring.kernels',
                     'uav_predict.self_scoring.recalibration',
                     'uav_predict.self_scoring.report'):
        assert expected in modules
    for excluded in ('uav_synth.ros.generator_node', 'uav_synth.commands.generate',
                     'uav_predict.analysis.cli.ratios', 'uav_predict.cli',
                     'uav_predict.evaluation_figures', 'uav_predict.ros.self_scoring_reader'):
        assert excluded not in modules


def test_no_core_imports_argparse(project_root: Path) -> None:
    offenders = [f'{name} (line {line})' for name, path in core_modules(project_root).items()
                 for module, line in _imports(path)
                 if module == 'argparse' or module.startswith('argparse.')]
    assert not offenders, ('argparse imported by cores (move the command line to a commands '
                           f'module): {", ".join(offenders)}')


def test_no_core_loads_matplotlib_or_rclpy(project_root: Path) -> None:
    modules = sorted(core_modules(project_root))
    argv = [sys.executable, '-c', _PROBE, ','.join(FORBIDDEN), *modules]
    result = subprocess.run(argv, cwd=project_root, capture_output=True, text=True,
                            timeout=TIMEOUT_S, check=False)
    assert result.returncode == 0, result.stderr
    first = json.loads(result.stdout.strip().splitlines()[-1])
    assert '<import error>' not in first, first['<import error>']
    assert not first, ('loaded on import of a core (import it inside the function that needs '
                       f'it): {", ".join(f"{p} by {m}" for p, m in first.items())}')


def test_uav_common_imports_neither_synthesis_nor_prediction(project_root: Path) -> None:
    """The shared package is the bottom layer: uav_synth and uav_predict import it, never the
    other way round (a cycle would make every command load both)."""
    offenders = [f'{path.relative_to(project_root)} (line {line})'
                 for path in sorted((project_root / 'uav_common').rglob('*.py'))
                 for module, line in _imports(path)
                 if module.split('.')[0] in ('uav_synth', 'uav_predict')]
    assert not offenders, f'uav_common imports a package above it: {", ".join(offenders)}'


def _module_imports(path: Path) -> list[str]:
    """The absolute imports at a module's top level, those under ``if TYPE_CHECKING:``
    included (a type-only cycle is still a cycle); ``from a import b`` gives ``a`` and
    ``a.b``, which is the module when ``b`` is one."""
    found = []

    def visit(statements: list[ast.stmt]) -> None:
        for node in statements:
            if isinstance(node, ast.Import):
                found.extend(alias.name for alias in node.names)
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                found.append(node.module)
                found.extend(f'{node.module}.{alias.name}' for alias in node.names)
            elif isinstance(node, ast.If):
                visit(node.body)
                visit(node.orelse)

    visit(ast.parse(path.read_text(encoding='utf-8'), filename=str(path)).body)
    return found


def test_the_self_scoring_modules_import_in_one_direction(project_root: Path) -> None:
    """config and kernels at the bottom, offline at the top: no module of the subpackage
    imports, even for types only, one that imports it back."""
    package = project_root / 'uav_predict' / 'self_scoring'
    graph = {_module_name(project_root, path): path for path in sorted(package.glob('*.py'))}
    edges = {name: {m for m in _module_imports(path) if m in graph and m != name}
             for name, path in graph.items()}
    done: set[str] = set()

    def cycle_from(name: str, trail: tuple[str, ...]) -> tuple[str, ...] | None:
        if name in trail:
            return (*trail[trail.index(name):], name)
        if name in done:
            return None
        for imported in sorted(edges[name]):
            found = cycle_from(imported, (*trail, name))
            if found:
                return found
        done.add(name)
        return None

    cycles = [found for name in sorted(graph) if (found := cycle_from(name, ()))]
    assert not cycles, f'import cycle: {" -> ".join(cycles[0])}'


def _package_imports(root: Path, package: str, imported: str) -> list[tuple[str, int, str]]:
    """``(module, line, imported module)`` of every import of package ``imported`` in the
    modules of ``package`` (all of them: cores, nodes and command lines)."""
    return [(_module_name(root, path), line, module)
            for path in sorted((root / package).rglob('*.py'))
            for module, line in _imports(path)
            if module.split('.')[0] == imported]


def test_uav_synth_imports_nothing_of_uav_predict(project_root: Path) -> None:
    offenders = [f'{name} (line {line}: {module})'
                 for name, line, module in _package_imports(project_root, 'uav_synth',
                                                            'uav_predict')]
    assert not offenders, f'uav_synth imports uav_predict: {", ".join(offenders)}'


def test_uav_predict_imports_uav_synth_only_to_read_synthetic_datasets(
        project_root: Path) -> None:
    found = _package_imports(project_root, 'uav_predict', 'uav_synth')
    offenders = [f'{name} (line {line}: {module})' for name, line, module in found
                 if name != SYNTHETIC_DATASET_READER]
    assert not offenders, (
        'uav_predict imports uav_synth outside the dataset reader (shared plumbing belongs '
        f'in uav_common, dataset reading in {SYNTHETIC_DATASET_READER}): {", ".join(offenders)}')
    assert any(name == SYNTHETIC_DATASET_READER for name, _, _ in found), (
        f'{SYNTHETIC_DATASET_READER} no longer reads uav_synth datasets: update the rule')
