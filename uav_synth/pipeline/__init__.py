"""Synthetic trajectory generation, one batched pipeline: sample -> plan -> fly -> project ->
check (see :mod:`uav_synth.pipeline.run`).

Modules: ``config`` (SynthConfig, ChecksConfig, Rejection, GenerationResult), ``sampling``
(draws and group geometry), ``stages`` (plan, frames, flight, projection), ``checks`` (one
function per sanity check), ``run`` (the batch, chunks, worker processes and ``generate``).
"""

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
from uav_synth.pipeline.run import (
    CHUNK_SIZE,
    generate,
    generate_batch,
    generate_chunk,
    generate_one,
)

__all__ = ['CHUNK_SIZE', 'FLIGHT_MODES', 'OUTSIDE_POLICIES', 'PD_FLIGHT_RATE_HZ',
           'REJECTION_REASONS', 'ChecksConfig', 'GenerationError', 'GenerationResult',
           'Rejection', 'SynthConfig', 'generate', 'generate_batch', 'generate_chunk',
           'generate_one']
