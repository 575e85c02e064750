"""Benchmark of the simulated flight: flight seconds per wall second, and its generation cost.

Prints (1) simulated flight seconds per wall-clock second for one flight and for a batch of
flights integrated together, and (2) the wall time per accepted trajectory of
``uav_synth.generator.generate`` with ``flight='plan'`` (the baseline, measured in the same
run) and with ``flight='pd'``, same seeds. Runs in tens of seconds; ``--count`` scales it.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from uav_synth.flight import FlatOutputs, SimulationConfig, fly_flat_outputs


def circle(duration_s: float, rate_hz: float, speed_mps: float = 2.0) -> FlatOutputs:
    t = np.arange(round(duration_s * rate_hz) + 1) / rate_hz
    radius = 5.0
    w = speed_mps / radius
    c, s, z = np.cos(w * t), np.sin(w * t), np.zeros_like(t)
    return FlatOutputs(t, np.stack([radius * c, radius * s, z + 5], 1),
                       np.stack([-radius * w * s, radius * w * c, z], 1),
                       np.stack([-radius * w**2 * c, -radius * w**2 * s, z], 1),
                       np.stack([radius * w**3 * s, -radius * w**3 * c, z], 1), z, z)


def bench_integration(rate_hz: float, duration_s: float) -> None:
    config = SimulationConfig(rate_hz=rate_hz)
    for batch in (1, 16, 64):
        references = [circle(duration_s, rate_hz, 1.0 + i % 5) for i in range(batch)]
        start = time.perf_counter()
        fly_flat_outputs(references, config=config)
        wall = time.perf_counter() - start
        print(f'  {rate_hz:5.0f} Hz, batch {batch:3d}: {batch * duration_s / wall:8.1f} '
              f'flight s per wall s ({wall / batch * 1e3:7.1f} ms per {duration_s:g} s flight)')


def bench_generation(count: int, seed: int) -> None:
    from uav_synth.generator import SynthConfig, generate

    results = {}
    for flight in ('plan', 'pd'):
        start = time.perf_counter()
        result = generate(SynthConfig(flight=flight), count, seed)
        wall = time.perf_counter() - start
        results[flight] = wall
        frames = sum(r.frames for r in result.records)
        print(f'  flight={flight:4s}: {wall / count * 1e3:8.1f} ms per accepted trajectory '
              f'({result.candidates} candidates, {frames} frames, rejections '
              f'{result.rejections})')
    print(f'  flight=pd adds {(results["pd"] - results["plan"]) / count * 1e3:.1f} ms per '
          f'accepted trajectory ({results["pd"] / results["plan"]:.1f}x the plan-only time)')


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument('--count', type=int, default=3, help='accepted trajectories per mode')
    parser.add_argument('--seed', type=int, default=0)
    parser.add_argument('--duration-s', type=float, default=2.0)
    args = parser.parse_args()
    print('integration (RK4 + nested PD, numpy batch):')
    for rate in (500.0, 200.0):
        bench_integration(rate, args.duration_s)
    print(f'generation, {args.count} accepted trajectories, seed {args.seed}:')
    bench_generation(args.count, args.seed)


if __name__ == '__main__':
    main()
