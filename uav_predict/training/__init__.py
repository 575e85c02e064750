"""Training the RNN-MDN on synthetic tracks (the core of ``uav-predict train``, whose
command line is :mod:`uav_predict.commands.train`).

Modules: :mod:`~uav_predict.training.config` (the run's settings),
:mod:`~uav_predict.training.loop` (:func:`~uav_predict.training.loop.train`, the epochs),
:mod:`~uav_predict.training.record` (the files of MODEL_DIR),
:mod:`~uav_predict.training.resume` (``last.pt`` and ``--resume``) and
:mod:`~uav_predict.training.ensemble` (``--seeds``, ``--workers``).

The core, ``train``, takes a list of ``[T, 2]`` pixel tracks, so it does not depend on the
dataset file format. Windows of ``observed`` + ``horizon`` points are cut from every track with
a configurable stride and held as one tensor; the validation split is by trajectory (all
windows of a track are on one side), so overlapping windows cannot leak into validation.

MODEL_DIR receives, each written atomically: ``model.pt`` (best validation NLL), ``last.pt``
(everything needed to resume: model, optimizer, scheduler, RNG states, epoch, history),
``config.yaml`` (model, augment and train config, seed, data path, exact command line),
``history.csv`` and ``training_curve.png``. A resumed run continues exactly where the
interrupted one stopped: same windows, same shuffles, same weights as an uninterrupted run.

A ``model.pt`` is always the model of a finished run. While the run trains, the best
checkpoint so far is ``model.partial.pt``; only when the run finishes (epoch limit or early
stop) is it renamed to ``model.pt``, the run's last step. A run that was killed, interrupted
or diverged therefore leaves ``model.partial.pt`` and ``last.pt`` but no ``model.pt``
(:func:`uav_predict.predictors.rnn_mdn.load_predictor` refuses the folder and says so; the
partial file can still be loaded by its path), and ``--resume`` finishes it. A resume that
raises the epoch limit of a finished run keeps that run's ``model.pt`` until it finishes in
turn (then with the better of the two). A run also removes, on start, the hidden temporary
files a killed run left beside its outputs (``.training_curve.XXXXXXXX.png``,
``.last.pt.XXXXXXXX.tmp``, ...: exactly the names :mod:`uav_common.files` gives them).

With ``--seeds`` (``train_ensemble``) MODEL_DIR becomes an ensemble: one member run per
seed in ``MODEL_DIR/seed<S>/`` (each exactly the run ``--seed S --out MODEL_DIR/seed<S>``
would write) and, once every member has finished, ``MODEL_DIR/ensemble.yaml``, which
:func:`uav_predict.predictors.rnn_mdn.load_predictor` loads as their equal-weight mixture.
``--workers N`` trains N members at a time, one spawned process each (each with
``train.num_threads`` torch threads).
"""
