"""Property-based tests: any YAML document through the config loaders gives a valid config or
a one-line ConfigError, never another exception.

Documents are built from the real dataclasses (every field name, nested sections), with
values that are sometimes plausible for the field's type and sometimes anything at all
(other types, booleans for numbers, huge integers, NaN, nested junk), plus unknown keys,
sections of the wrong type, arbitrary YAML text and arbitrary bytes.
"""

from __future__ import annotations

import dataclasses
import tempfile
import types
import typing
from pathlib import Path
from typing import Any

from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from uav_common.configuration import from_mapping, load_yaml, to_mapping
from uav_common.errors import ConfigError
from uav_predict.training.config import RunConfig, load_run_config
from uav_synth.pipeline import SynthConfig

EXAMPLES = 300
FUZZ = settings(max_examples=EXAMPLES, deadline=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])

_scalars = st.one_of(st.none(), st.booleans(), st.integers(), st.floats(),
                     st.text(max_size=12), st.sampled_from(['1e6', '10', 'nan', '.inf', '']))
junk = st.recursive(_scalars, lambda inner: st.one_of(
    st.lists(inner, max_size=4), st.dictionaries(st.text(max_size=8), inner, max_size=4)),
    max_leaves=12)
numbers = st.one_of(st.integers(-3, 100), st.floats(-1e3, 1e4), st.floats(),
                    st.sampled_from([0, 1, 2, 10**400, -10**400, 2**63, True, False]))


def _choices(cls: type, name: str) -> list[str]:
    """Strings the field accepts, from the module's constants (so valid configs occur)."""
    known = {'mode': ['static', 'sinusoid', 'tracking', 'ptz', 'mixed'],
             'sensor': ['paper', 'anti_uav_ir', 'anti_uav_eo'],
             'start_velocity': ['rest', 'free', 'sampled'],
             'end_velocity': ['rest', 'free', 'sampled'], 'outside': ['reject', 'longest_run'],
             'flight': ['plan', 'pd'], 'baseline': ['least_squares', 'kalman_cv', 'none'],
             'jump_distribution': ['uniform', 'log_uniform']}
    return known.get(name, ['x'])


def _value(hint: Any, cls: type, name: str) -> st.SearchStrategy[Any]:
    """Values for a field of annotation ``hint``: mostly of that type, sometimes junk."""
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(hint) if a is not type(None)]
        return st.one_of(st.none(), *(_value(a, cls, name) for a in args))
    if dataclasses.is_dataclass(hint):
        return st.one_of(_section(hint), junk)
    if origin is tuple:
        args = typing.get_args(hint)
        element = _value(args[0], cls, name)
        if len(args) == 2 and args[1] is Ellipsis:
            typed = st.lists(element, max_size=6)
        else:
            typed = st.one_of(st.lists(element, min_size=len(args), max_size=len(args)),
                              st.lists(numbers, min_size=len(args), max_size=len(args)).map(
                                  sorted if all(a in (int, float) for a in args) else list))
        return st.one_of(typed, st.lists(element, max_size=4), junk)
    if hint is bool:
        return st.one_of(st.booleans(), junk)
    if hint in (int, float):
        return st.one_of(numbers, junk)
    if hint is str:
        return st.one_of(st.sampled_from(_choices(cls, name)), junk)
    return junk


def _section(cls: type) -> st.SearchStrategy[dict[str, Any]]:
    hints = typing.get_type_hints(cls)
    optional = {f.name: st.deferred(lambda f=f: _value(hints[f.name], cls, f.name))
                for f in dataclasses.fields(cls)}
    known = st.fixed_dictionaries({}, optional=optional)
    unknown = st.dictionaries(st.text(max_size=6), junk, min_size=1, max_size=2)
    return st.one_of(known, known, known, st.builds(lambda a, b: {**a, **b}, known, unknown))


def documents(cls: type) -> st.SearchStrategy[Any]:
    return st.one_of(_section(cls), _section(cls), _section(cls), junk)


def _load(loader: Any, cls: type, path: Path) -> None:
    """Either a valid config that survives a round trip, or a one-line ConfigError."""
    try:
        config = loader(path)
    except ConfigError as exc:
        text = str(exc)
        assert text and '\n' not in text and len(text) < 4000, text
        event('ConfigError')
        return
    event('valid config')
    assert isinstance(config, cls)
    assert from_mapping(cls, to_mapping(config)) == config


def _write_yaml(directory: str, document: Any) -> Path:
    import yaml

    path = Path(directory) / 'config.yaml'
    path.write_text(yaml.safe_dump(document, allow_unicode=True), encoding='utf-8')
    return path


@FUZZ
@given(document=documents(SynthConfig))
def test_synth_config_documents(document: Any) -> None:
    with tempfile.TemporaryDirectory() as directory:
        _load(lambda p: load_yaml(SynthConfig, p), SynthConfig,
              _write_yaml(directory, document))


@FUZZ
@given(document=documents(RunConfig))
def test_training_config_documents(document: Any) -> None:
    with tempfile.TemporaryDirectory() as directory:
        _load(load_run_config, RunConfig, _write_yaml(directory, document))


yaml_text = st.one_of(
    st.text(max_size=200),
    st.text(alphabet='[]{}:,-&*!|>\'"#%@` \n\t.0123456789eEnaNtrufl~?', max_size=120),
    # Deep nesting is cheap only up to a few hundred levels (PyYAML's scanner is quadratic
    # until the recursion limit); the 100k-deep file is a regression test of its own.
    st.builds(lambda n, tail: '[' * n + tail, st.integers(0, 300), st.text(max_size=5)),
    st.sampled_from(['camera: &a [*a]', 'a: 2001-13-14', 'a: !!binary "%%%"', 'a: !!int x',
                     '--- 1\n--- 2', 'camera:\n  near_m: !!float "1e"', '? [1, 2]\n: 3']))


@FUZZ
@given(text=yaml_text, raw=st.binary(max_size=200), use_raw=st.booleans())
def test_arbitrary_files(text: str, raw: bytes, use_raw: bool) -> None:
    with tempfile.TemporaryDirectory() as directory:
        path = Path(directory) / 'config.yaml'
        if use_raw:
            path.write_bytes(raw)
        else:
            path.write_text(text, encoding='utf-8', errors='surrogatepass')
        _load(lambda p: load_yaml(SynthConfig, p), SynthConfig, path)
        _load(load_run_config, RunConfig, path)
