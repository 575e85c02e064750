"""RNN-MDN checkpoints: a ``state_dict`` plus the configuration, as plain data.

A checkpoint is untrusted input: it is read with ``torch.load(weights_only=True)`` (tensors,
plain containers and numbers only, no pickled objects) and checked before use. Layout of the
saved dict::

    format: 'uav_predict.rnn_mdn'     # tells our checkpoints from any other .pt file
    version: 1
    model_config: {...}               # ModelConfig as a plain dict
    state_dict: {...}                 # MdnLstm.state_dict()
    ... anything else the caller adds (training state of last.pt: optimizer, scheduler,
        epoch, RNG states, history)

Every failure (missing, truncated, corrupt, foreign, mismatched) raises
:class:`uav_predict.errors.CheckpointError` naming the file and the problem. Files are written
atomically (:func:`uav_common.files.atomic_write_bytes`), so a crash mid-save leaves the
previous checkpoint intact.
"""

from __future__ import annotations

import io
import pickle
import re
import struct
import warnings
import zipfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch

from uav_common.configuration import from_mapping, to_mapping
from uav_common.errors import ConfigError, excerpt
from uav_common.files import atomic_write_bytes
from uav_predict.errors import CheckpointError
from uav_predict.model import MAX_PARAMETERS, MdnLstm, ModelConfig

FORMAT = 'uav_predict.rnn_mdn'
VERSION = 1


def save_checkpoint(path: str | Path, model: MdnLstm, **extra: Any) -> Path:
    """Write ``model`` (weights + config) and ``extra`` plain data to ``path`` atomically.

    Args:
        path: Destination file (``.pt``).
        model: The network; its ``config`` is stored as a plain dict.
        **extra: Further entries (tensors, plain containers, numbers, strings).
    """
    payload = {'format': FORMAT, 'version': VERSION, 'model_config': to_mapping(model.config),
               'state_dict': model.state_dict(), **extra}
    buffer = io.BytesIO()
    torch.save(payload, buffer)
    return atomic_write_bytes(path, buffer.getvalue())


#: Largest checkpoint file read: the largest model the config bounds allow (float64 weights,
#: twice over for the optimizer state of a partial run) with room for the rest.
MAX_CHECKPOINT_BYTES = 2 * 8 * MAX_PARAMETERS + 64 * 1024**2


def read_checkpoint(path: str | Path) -> dict[str, Any]:
    """The checked contents of a checkpoint file (weights not yet loaded into a model).

    Raises:
        CheckpointError: If the file is missing, unreadable, truncated or corrupt, or not a
            uav_predict RNN-MDN checkpoint.
    """
    path = Path(path)
    if not path.is_file():
        msg = f'checkpoint {path} does not exist or is not a file'
        raise CheckpointError(msg)
    try:
        size = path.stat().st_size
        if size > MAX_CHECKPOINT_BYTES:
            msg = (f'checkpoint {path} is {size} bytes, more than any model this project '
                   f'builds ({MAX_CHECKPOINT_BYTES} at most)')
            raise CheckpointError(msg)
        # from memory: a read past the end of a BytesIO returns what is there, so a length
        # field claiming gigabytes (5 bytes suffice in the legacy pickle format) allocates
        # nothing, where a file object would allocate the whole claimed length first
        buffer = io.BytesIO(path.read_bytes())
        with warnings.catch_warnings():
            # torch warns (in two lines naming its installation) about a pickle it then refuses
            # to load; the CheckpointError below is the one message about the file.
            warnings.simplefilter('ignore')
            data = torch.load(buffer, map_location='cpu', weights_only=True)
    except (RuntimeError, EOFError, OSError, ValueError, zipfile.BadZipFile,
            pickle.UnpicklingError, KeyError, AttributeError, TypeError, IndexError,
            OverflowError, RecursionError, struct.error, MemoryError) as exc:
        msg = (f'checkpoint {path} is truncated, corrupt or not a safe torch file '
               f'(torch.load(weights_only=True) failed: {_load_failure(exc)})')
        raise CheckpointError(msg) from exc
    if not isinstance(data, Mapping) or not _is(data.get('format'), FORMAT):
        if isinstance(data, Mapping) and data and all(isinstance(v, torch.Tensor)
                                                      for v in data.values()):
            what = f'a bare state_dict with keys {_key_list(list(data)[:4])}, ...'
        else:
            what = f'a {type(data).__name__} without format={FORMAT!r}'
        msg = f'checkpoint {path} is not a uav_predict RNN-MDN checkpoint: it holds {what}'
        raise CheckpointError(msg)
    if not _is(data.get('version'), VERSION):
        msg = (f'checkpoint {path} has format version {excerpt(data.get("version"))}; '
               f'this code reads version {VERSION}')
        raise CheckpointError(msg)
    for key, kind in (('model_config', Mapping), ('state_dict', Mapping)):
        if not isinstance(data.get(key), kind):
            msg = f'checkpoint {path} lacks a {key!r} mapping'
            raise CheckpointError(msg)
    return dict(data)


_ANSI_ESCAPE = re.compile(r'\x1b\[[0-9;]*[A-Za-z]')
_WEIGHTS_UNPICKLER = 'WeightsUnpickler error:'
_DETAIL_CHARS = 200


def _load_failure(exc: BaseException) -> str:
    """Why ``torch.load`` failed, in one line without terminal escapes.

    A refused pickle's message is a paragraph of advice (load it with ``weights_only=False``)
    around the reason; only the reason is kept (``Unsupported global: GLOBAL __main__.Foo was
    not an allowed global by default``).
    """
    text = _ANSI_ESCAPE.sub('', str(exc))
    if _WEIGHTS_UNPICKLER in text:
        text = text.split(_WEIGHTS_UNPICKLER, 1)[1]
        text = text.split('. Please use', 1)[0]
    lines = [line.strip() for line in text.splitlines() if line.strip()]
    if not lines:
        return type(exc).__name__
    return lines[0] if len(lines[0]) <= _DETAIL_CHARS else f'{lines[0][:_DETAIL_CHARS]}...'


#: Inputs a checkpoint's model config may lack, and what its network then reads: a config
#: without the key comes from a network built without that input.
ABSENT_INPUTS = {'presence_input': False}


def _with_input_keys(stored: Any) -> Any:
    """``stored`` (a checkpoint's model config) with :data:`ABSENT_INPUTS` filled in where
    missing, so the input defaults of today's :class:`ModelConfig` never apply to it."""
    if not isinstance(stored, Mapping):
        return stored  # from_mapping names the problem
    return {**ABSENT_INPUTS, **stored}


def model_from_checkpoint(data: Mapping[str, Any], path: str | Path) -> MdnLstm:
    """Build the model described by checked checkpoint contents and load its weights.

    Raises:
        CheckpointError: If the stored config is invalid or does not match the weights.
    """
    try:
        # Checked (types, bounds, total size) before the network is built: the config of an
        # untrusted file must not decide how much memory the construction allocates.
        config = from_mapping(ModelConfig, _with_input_keys(data['model_config']),
                              where='model_config')
    except ConfigError as exc:
        msg = f'checkpoint {path} has an invalid model config: {exc}'
        raise CheckpointError(msg) from exc
    model = MdnLstm(config)
    state = data['state_dict']
    expected = model.state_dict()
    missing = sorted(set(expected) - set(state))
    unexpected = sorted(set(state) - set(expected), key=repr)
    wrong_shape = sorted(k for k in set(expected) & set(state)
                         if not isinstance(state[k], torch.Tensor)
                         or state[k].shape != expected[k].shape
                         or state[k].dtype != expected[k].dtype)
    if missing or unexpected or wrong_shape:
        parts = []
        if missing:
            parts.append(f'missing {", ".join(missing)}')
        if unexpected:
            parts.append(f'unexpected {_key_list(unexpected)}')
        if wrong_shape:
            parts.append('wrong shape or dtype ' + ', '.join(
                f'{k} {_shape(state[k])} != {tuple(expected[k].shape)} {expected[k].dtype}'
                for k in wrong_shape))
        msg = (f'checkpoint {path}: weights do not match its model config '
               f'({"; ".join(parts)})')
        raise CheckpointError(msg)
    if not all(torch.isfinite(v).all() for v in state.values() if v.is_floating_point()):
        msg = f'checkpoint {path} contains non-finite weights'
        raise CheckpointError(msg)
    model.load_state_dict(state)
    model.eval()
    return model


def _is(value: Any, expected: Any) -> bool:
    """``value == expected`` for a value of the same type (a tensor or list never equals)."""
    return type(value) is type(expected) and value == expected


def _key_list(keys: list[Any]) -> str:
    """Dictionary keys from an untrusted file, quoted when not plain names, on one line."""
    return ', '.join(k if isinstance(k, str) and k.isprintable() and len(k) <= 80
                     else excerpt(k) for k in keys[:20]) + (', ...' if len(keys) > 20 else '')


def _shape(value: Any) -> str:
    if isinstance(value, torch.Tensor):
        return f'{tuple(value.shape)} {value.dtype}'
    return f'({type(value).__name__})'


def load_model(path: str | Path) -> MdnLstm:
    """Read and check a checkpoint file, return the model in eval mode."""
    return model_from_checkpoint(read_checkpoint(path), path)
