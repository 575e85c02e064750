"""Benchmark: evaluating anti_uav410/val with every model, and the vectorised Kalman filter.

Prints (1) the wall time of the whole offline evaluation (read annotations, cut windows,
predict with every model, score) against the 30 s target, and (2) the vectorised Kalman
filter against a loop of filterpy filters on the same windows (the loop runs on a subset and
is reported per window, so the run stays short).

Usage: ``.venv/bin/python benchmarks/bench_evaluate.py [--data ../shared/data] [--model DIR]
[--loop-windows 1000]``. Without ``--model`` (and no shipped default) an untrained RNN-MDN
of the default architecture stands in: its speed is the same as a trained one's.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import torch
from filterpy.kalman import KalmanFilter

from uav_predict.data.annotations import read_annotations
from uav_predict.data.windows import cut_windows
from uav_predict.evaluation import evaluate_predictors
from uav_predict.model import MdnLstm, ModelConfig
from uav_predict.predictors.kalman import KalmanCV, cv_model
from uav_predict.predictors.registry import build_predictor, default_model_dir
from uav_predict.predictors.rnn_mdn import RnnMdnPredictor, load_predictor

ROOT = Path(__file__).resolve().parents[1]


def filterpy_loop(observed_px: np.ndarray, kalman: KalmanCV) -> np.ndarray:
    """``[W, N, 2]`` predicted means from one filterpy filter per window."""
    F, Q, H, R = cv_model(kalman.config)
    out = np.empty((len(observed_px), kalman.horizon, 2))
    v0 = kalman.config.initial_velocity_var
    for w, track in enumerate(observed_px):
        kf = KalmanFilter(dim_x=4, dim_z=2)
        kf.F, kf.Q, kf.H, kf.R = F, Q, H, R
        kf.x = np.array([track[0, 0], 0.0, track[0, 1], 0.0])
        kf.P = np.diag([R[0, 0], v0, R[1, 1], v0])
        for z in track[1:]:
            kf.predict()
            kf.update(z)
        for n in range(kalman.horizon):
            kf.predict()
            out[w, n] = H @ kf.x
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--data', type=Path, default=ROOT.parent / 'shared' / 'data')
    parser.add_argument('--model', type=Path, default=None)
    parser.add_argument('--loop-windows', type=int, default=1000)
    args = parser.parse_args()
    val = args.data / 'anti_uav410' / 'val'

    if args.model is not None or default_model_dir() is not None:
        rnn = load_predictor(args.model or default_model_dir())
        rnn_label = 'trained'
    else:
        torch.manual_seed(0)
        rnn = RnnMdnPredictor(MdnLstm(ModelConfig()))
        rnn_label = 'untrained stand-in'
    predictors = [rnn] + [build_predictor(n) for n in ('kalman_cv', 'linear', 'linear_last2',
                                                       'last_point')]

    start = time.perf_counter()
    windows = cut_windows(read_annotations(val))
    read_s = time.perf_counter() - start
    timings = {}
    for predictor in predictors:
        t0 = time.perf_counter()
        evaluate_predictors([predictor], windows)
        timings[predictor.name] = time.perf_counter() - t0
    total = time.perf_counter() - start
    print(f'anti_uav410/val: {len(windows)} windows ({int(windows.clean.sum())} clean), '
          f'torch threads {torch.get_num_threads()}')
    print(f'  read + cut windows      {read_s:7.2f} s')
    for name, seconds in timings.items():
        extra = f' ({rnn_label})' if name == 'rnn_mdn' else ''
        print(f'  {name:<22s}  {seconds:7.2f} s{extra}')
    print(f'  total                   {total:7.2f} s   (target < 30 s)')

    kalman = KalmanCV()
    t0 = time.perf_counter()
    vectorised = kalman.predict(windows.observed_px)
    vec_s = time.perf_counter() - t0
    subset = windows.observed_px[:args.loop_windows]
    t0 = time.perf_counter()
    looped = filterpy_loop(subset, kalman)
    loop_s = time.perf_counter() - t0
    err = float(np.max(np.abs(looped - vectorised.point_px()[:len(subset)])))
    per_vec = vec_s / len(windows) * 1e6
    per_loop = loop_s / len(subset) * 1e6
    print(f'Kalman, vectorised numpy: {vec_s:.3f} s for {len(windows)} windows '
          f'({per_vec:.1f} us/window)')
    print(f'Kalman, filterpy loop:    {loop_s:.3f} s for {len(subset)} windows '
          f'({per_loop:.1f} us/window, ~{per_loop * len(windows) / 1e6:.1f} s for all); '
          f'speed-up x{per_loop / per_vec:.0f}, max mean difference {err:.1e} px')


if __name__ == '__main__':
    main()
