"""Synthetic trajectory generation, one batched pipeline: sample -> plan -> fly -> project ->
check (see :mod:`uav_synth.pipeline.batch` and :mod:`uav_synth.pipeline.run`).

Modules: ``config`` (SynthConfig, ChecksConfig, Rejection, GenerationResult), ``sampling``
(draws and group geometry), ``stages`` (plan, frames, flight, projection), ``checks`` (one
function per sanity check), ``batch`` (one batch of candidates through the stages), ``run``
(chunks, worker processes and ``generate``).
"""

from uav_synth.pipeline.batch import generate_batch, generate_one
from uav_synth.pipeline.config import (
    FLIGHT_MODES,
    OUTSIDE_POLICIES,
    PD_FLIGHT_RATE_HZ,
    REJECTION_REASONS,
    ChecksConfig,
    GenerationError,
    GenerationResult,
    Rejection,
    SynthConfig,
)
from uav_synth.pipeline.run import CHUNK_SIZE, generate, generate_chunk

__all__ = ['CHUNK_SIZE', 'FLIGHT_MODES', 'OUTSIDE_POLICIES', 'PD_FLIGHT_RATE_HZ',
           'REJECTION_REASONS', 'ChecksConfig', 'GenerationError', 'GenerationResult',
           'Rejection', 'SynthConfig', 'generate', 'generate_batch', 'generate_chunk',
           'generate_one']
