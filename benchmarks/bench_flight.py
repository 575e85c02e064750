"""Benchmark of the simulated flight: flight seconds per wall second, and its generation cost.

Prints (1) simulated flight seconds per wall-clock second for one flight and for a batch of
flights integrated together, at 500 and 200 Hz, and (2) for ``flight='pd'`` generation the
seconds per accepted trajectory of the baseline (one flight at a time at 500 Hz; timed on
every flown plan, one at a time) and of the batched generator, plus the
tracking error at 500 and 200 Hz on the same generated plans (how the generator's rate was
chosen). Runs in about a minute; ``--candidates`` scales it.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import time
from pathlib import Path

import numpy as np

from uav_synth.errors import InfeasibleError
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


def bench_generation(candidates: int, seed: int) -> None:
    """Seconds per accepted pd trajectory: old (one flight at a time, 500 Hz) vs batched."""
    from uav_common.configuration import load_yaml
    from uav_synth.camera import project_world
    from uav_synth.flight import fly_pd, fly_pd_batch
    from uav_synth.pipeline import PD_FLIGHT_RATE_HZ, Rejection, SynthConfig, generate_batch
    from uav_synth.pipeline.sampling import sample_scene
    from uav_synth.pipeline.stages import plan_scene

    # The paper preset's scenes (10-30 m, 1-8 m/s), flown.
    paper = Path(__file__).resolve().parents[1] / 'config' / 'paper' / 'synth.yaml'
    config = dataclasses.replace(load_yaml(SynthConfig, paper), flight='pd')
    # The plans the baseline flies: those whose planned track stays in view.
    flown = []
    for i in range(candidates):
        rng = np.random.default_rng(np.random.SeedSequence([seed, i]))
        scene = sample_scene(rng, config)
        trajectory, times = plan_scene(scene)
        t = np.arange(int(np.floor(times.sum() * scene.fps + 1e-9)) + 1) / scene.fps
        _, _, visible = project_world(scene.intrinsics, trajectory.position.evaluate(t),
                                      scene.camera_position_world,
                                      scene.base_rotation_world_from_camera)
        if visible.all() and len(t) >= config.checks.min_frames:
            flown.append((trajectory, t, scene))
    start = time.perf_counter()
    result = generate_batch(config, seed, range(candidates))
    new_wall = time.perf_counter() - start
    accepted = sum(not isinstance(r, Rejection) for r in result)
    sample = flown
    start = time.perf_counter()
    for trajectory, t, _ in sample:
        with contextlib.suppress(InfeasibleError):  # infeasible plans cost their check only
            fly_pd(trajectory, t)
    per_flight = (time.perf_counter() - start) / max(len(sample), 1)
    old_estimate = per_flight * len(flown) / max(accepted, 1)
    print(f'  {candidates} candidates, {len(flown)} flown (plan in view), {accepted} accepted')
    print(f'  before: one flight at a time at 500 Hz: {per_flight:.2f} s per flight (mean of '
          f'{len(sample)}) -> {old_estimate:.2f} s per accepted trajectory')
    print(f'  after:  batched generate_batch at {PD_FLIGHT_RATE_HZ:g} Hz: '
          f'{new_wall / max(accepted, 1):.3f} s per accepted trajectory '
          f'({new_wall:.1f} s for the {candidates} candidates)')

    # Tracking accuracy: the same plans flown at 500 Hz and at 200 Hz.
    from uav_synth.flight import SimulationConfig

    plans = [p for p, _, _ in flown]
    times = [t for _, t, _ in flown]
    runs = {rate: fly_pd_batch(plans, times, config=SimulationConfig(rate_hz=rate))
            for rate in (500.0, 200.0)}
    diff_m, diff_px, err = 0.0, 0.0, {500.0: 0.0, 200.0: 0.0}
    for i, (plan, t, scene) in enumerate(flown):
        a, b = runs[500.0][i], runs[200.0][i]
        if isinstance(a, Exception) or isinstance(b, Exception):
            continue
        planned = plan.position.evaluate(t)
        for rate, run in ((500.0, a), (200.0, b)):
            err[rate] = max(err[rate], float(np.linalg.norm(run[0] - planned, axis=1).max()))
        diff_m = max(diff_m, float(np.linalg.norm(a[0] - b[0], axis=1).max()))
        R = scene.base_rotation_world_from_camera
        uv_a, _, _ = project_world(scene.intrinsics, a[0], scene.camera_position_world, R)
        uv_b, _, _ = project_world(scene.intrinsics, b[0], scene.camera_position_world, R)
        diff_px = max(diff_px, float(np.linalg.norm(uv_a - uv_b, axis=1).max()))
    print(f'  max tracking error vs plan: 500 Hz {err[500.0] * 100:.2f} cm, 200 Hz '
          f'{err[200.0] * 100:.2f} cm; 500 vs 200 Hz flights differ by at most '
          f'{diff_m * 1000:.3f} mm = {diff_px:.4f} px')


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument('--candidates', type=int, default=48,
                        help='pd candidates generated (about a third are flown)')
    parser.add_argument('--seed', type=int, default=0)
    parser.add_argument('--duration-s', type=float, default=2.0)
    args = parser.parse_args()
    print('integration (RK4 + nested PD, numpy batch):')
    for rate in (500.0, 200.0):
        bench_integration(rate, args.duration_s)
    print(f'generation with flight=pd, seed {args.seed}:')
    bench_generation(args.candidates, args.seed)


if __name__ == '__main__':
    main()
