"""Training the RNN-MDN on synthetic tracks (the core of ``uav-predict train``, whose
command line is :mod:`uav_predict.commands.train`).

Modules: :mod:`~uav_predict.training.config` (the run's settings),
:mod:`~uav_predict.training.loop` (:func:`~uav_predict.training.loop.train`, the epochs),
:mod:`~uav_predict.training.record` (the files of MODEL_DIR),
:mod:`~uav_predict.training.resume` (``last.pt`` and ``--resume``) and
:mod:`~uav_predict.training.ensemble` (``--seeds``, ``--workers``).

``train`` takes a list of ``[T, 2]`` pixel tracks (no dependence on the dataset format),
cuts windows of ``observed`` + ``horizon`` points with a stride and splits validation by
trajectory, so overlapping windows cannot leak into it. MODEL_DIR gets, each written
atomically, ``model.pt`` (best validation NLL; only once the run has finished: until then it
is ``model.partial.pt``), ``last.pt`` (everything to resume exactly), ``config.yaml``,
``history.csv`` and ``training_curve.png``. With ``--seeds`` it becomes an ensemble: one
member per ``seed<S>/`` and ``ensemble.yaml`` once all have finished. Details:
docs/TRAINING.md ("The model folder").
"""
