"""Property-based tests: any file through the checkpoint loader gives a predictor or a
CheckpointError, never another exception and never a huge allocation.

Inputs: ``torch.save`` of random checkpoint-shaped dicts (the real keys with random values:
model configs built from the real field names with plausible and absurd values, state dicts
that are real, perturbed or random), arbitrary bytes, and byte-level corruptions of a real
checkpoint. While the examples run, the address space is capped a fixed amount above what
the process already uses, so an allocation of gigabytes fails (and fails the test) instead of
swapping the machine.
"""

from __future__ import annotations

import io
import resource
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from uav_common.configuration import to_mapping
from uav_predict.checkpoint import FORMAT, VERSION, save_checkpoint
from uav_predict.errors import CheckpointError
from uav_predict.model import MdnLstm, ModelConfig
from uav_predict.predictors.rnn_mdn import EnsemblePredictor, RnnMdnPredictor, load_predictor

EXAMPLES = 250
FUZZ = settings(max_examples=EXAMPLES, deadline=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large,
                                       HealthCheck.function_scoped_fixture])
HEADROOM_BYTES = 2 * 1024**3
"""How much more address space the loader may map than the process holds before it runs."""

SMALL = ModelConfig(hidden_size=4, embedding_size=3, head_size=5, horizon=2)


def _vm_size_bytes() -> int:
    for line in Path('/proc/self/status').read_text().splitlines():
        if line.startswith('VmSize:'):
            return int(line.split()[1]) * 1024
    msg = 'no VmSize in /proc/self/status'
    raise RuntimeError(msg)


@pytest.fixture
def memory_cap() -> Iterator[None]:
    """RLIMIT_AS at the current size plus HEADROOM_BYTES, restored afterwards."""
    soft, hard = resource.getrlimit(resource.RLIMIT_AS)
    cap = _vm_size_bytes() + HEADROOM_BYTES
    if hard != resource.RLIM_INFINITY:
        cap = min(cap, hard)
    resource.setrlimit(resource.RLIMIT_AS, (cap, hard))
    try:
        yield
    finally:
        resource.setrlimit(resource.RLIMIT_AS, (soft, hard))


_sizes = st.one_of(st.integers(-3, 40), st.sampled_from([0, 4096, 4097, 10**6, 2**31, 2**63,
                                                          10**30, -1]),
                   st.floats(), st.sampled_from([1e6, 64.0, True, False, '64', None]))
_leaf = st.one_of(st.none(), st.booleans(), st.integers(), st.floats(), st.text(max_size=8),
                  st.builds(torch.tensor, st.lists(st.floats(), max_size=3)))
junk = st.recursive(_leaf, lambda inner: st.one_of(
    st.lists(inner, max_size=3), st.dictionaries(st.text(max_size=6), inner, max_size=3)),
    max_leaves=8)
_field_values = {
    'observed': _sizes, 'horizon': _sizes, 'components': _sizes, 'embedding_size': _sizes,
    'hidden_size': _sizes, 'head_size': _sizes,
    'residual': st.one_of(st.booleans(), junk), 'position_input': st.one_of(st.booleans(), junk),
    'presence_input': st.one_of(st.booleans(), junk),
    'baseline': st.one_of(st.sampled_from(['least_squares', 'kalman_cv', 'last_two', 'none']),
                          junk),
    'scale_floor_px': st.one_of(st.floats(), _sizes, junk),
    'min_sigma': st.one_of(st.floats(), _sizes, junk)}
model_configs = st.one_of(
    st.fixed_dictionaries({}, optional=_field_values),
    st.builds(lambda small, extra: {**small, **extra}, st.just(to_mapping(SMALL)),
              st.fixed_dictionaries({}, optional=_field_values)),
    st.dictionaries(st.one_of(st.text(max_size=6), st.integers()), junk, max_size=3), junk)


def _real_state() -> dict[str, torch.Tensor]:
    torch.manual_seed(0)
    return MdnLstm(SMALL).state_dict()


def _perturbed_state(draw: st.DrawFn) -> dict[Any, Any]:
    state = dict(_real_state())
    for key in draw(st.lists(st.sampled_from(sorted(state)), max_size=3, unique=True)):
        change = draw(st.sampled_from(['drop', 'shape', 'dtype', 'nan', 'junk']))
        if change == 'drop':
            del state[key]
        elif change == 'shape':
            state[key] = torch.zeros(draw(st.lists(st.integers(0, 5), max_size=3)))
        elif change == 'dtype':
            state[key] = state[key].to(draw(st.sampled_from(
                [torch.float64, torch.int64, torch.bool, torch.complex64, torch.float16])))
        elif change == 'nan':
            state[key] = torch.full_like(state[key], float('nan'))
        else:
            state[key] = draw(junk)
    if draw(st.booleans()):
        state[draw(st.one_of(st.text(max_size=6), st.integers()))] = draw(junk)
    return state


@st.composite
def state_dicts(draw: st.DrawFn) -> Any:
    kind = draw(st.sampled_from(['real', 'perturbed', 'random', 'junk']))
    if kind == 'real':
        return _real_state()
    if kind == 'perturbed':
        return _perturbed_state(draw)
    if kind == 'random':
        return draw(st.dictionaries(st.text(max_size=12), st.builds(
            torch.zeros, st.lists(st.integers(0, 4), max_size=3)), max_size=4))
    return draw(junk)


@st.composite
def checkpoint_payloads(draw: st.DrawFn) -> Any:
    payload: dict[Any, Any] = {
        'format': draw(st.one_of(st.just(FORMAT), junk)),
        'version': draw(st.one_of(st.just(VERSION), junk)),
        'model_config': draw(st.one_of(st.just(to_mapping(SMALL)), model_configs)),
        'state_dict': draw(state_dicts())}
    for key in draw(st.lists(st.sampled_from(sorted(payload)), max_size=2, unique=True)):
        del payload[key]
    payload.update(draw(st.dictionaries(st.text(max_size=6), junk, max_size=2)))
    return draw(st.one_of(st.just(payload), st.just(payload), st.just(payload), junk))


def _check_load(path: Path) -> None:
    """``load_predictor`` on ``path``: a predictor or a one-line CheckpointError."""
    try:
        predictor = load_predictor(path)
    except CheckpointError as exc:
        text = str(exc)
        assert text and '\n' not in text and len(text) < 4000, text
        event('CheckpointError')
        return
    event('valid predictor')
    assert isinstance(predictor, RnnMdnPredictor | EnsemblePredictor)
    observed = np.cumsum(np.ones((2, predictor.min_observations, 2)), axis=1)
    assert np.isfinite(predictor.predict(observed).mean_px).all()


@FUZZ
@given(payload=checkpoint_payloads())
def test_random_checkpoint_dicts(payload: Any, memory_cap: None) -> None:
    with tempfile.TemporaryDirectory() as directory:
        path = Path(directory) / 'model.pt'
        buffer = io.BytesIO()
        torch.save(payload, buffer)
        path.write_bytes(buffer.getvalue())
        _check_load(path)


def _real_checkpoint_bytes() -> bytes:
    with tempfile.TemporaryDirectory() as directory:
        torch.manual_seed(0)
        return save_checkpoint(Path(directory) / 'model.pt', MdnLstm(SMALL)).read_bytes()


REAL = _real_checkpoint_bytes()


@FUZZ
@given(raw=st.binary(max_size=400),
       edits=st.lists(st.tuples(st.integers(0, len(REAL) - 1), st.integers(0, 255)),
                      max_size=8),
       cut=st.one_of(st.none(), st.integers(0, len(REAL))),
       mode=st.sampled_from(['random', 'corrupted', 'corrupted', 'zip_prefix']))
def test_arbitrary_and_corrupted_files(raw: bytes, edits: list[tuple[int, int]],
                                       cut: int | None, mode: str, memory_cap: None) -> None:
    if mode == 'random':
        data = raw
    elif mode == 'zip_prefix':
        data = b'PK\x03\x04' + raw
    else:
        buffer = bytearray(REAL)
        for offset, value in edits:
            buffer[offset] = value
        data = bytes(buffer[:cut])
    with tempfile.TemporaryDirectory() as directory:
        path = Path(directory) / 'model.pt'
        path.write_bytes(data)
        _check_load(path)



@pytest.mark.parametrize('length', [b'\x00\x00\x00}', b'\xff\xff\xff\x7f', b'\xff\xff\xff\xff'])
def test_a_few_bytes_claiming_gigabytes_allocate_nothing(tmp_path: Path, length: bytes,
                                                         memory_cap: None) -> None:
    """A legacy-pickle string opcode with a 2-4 GB length in a 5-byte file: one
    CheckpointError under the address-space cap, not a MemoryError from reading that much."""
    path = tmp_path / 'model.pt'
    path.write_bytes(b'X' + length)
    with pytest.raises(CheckpointError) as info:
        load_predictor(path)
    assert '\n' not in str(info.value)


def test_a_file_larger_than_any_model_is_refused_unread(tmp_path: Path) -> None:
    from uav_predict.checkpoint import MAX_CHECKPOINT_BYTES

    path = tmp_path / 'model.pt'
    with path.open('wb') as handle:
        handle.truncate(MAX_CHECKPOINT_BYTES + 1)  # sparse: nothing is written or read
    with pytest.raises(CheckpointError, match='more than any model this project builds'):
        load_predictor(path)
