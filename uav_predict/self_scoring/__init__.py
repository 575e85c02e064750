"""Self-scoring: the predictor weighs the model against the Kalman filter, and recalibrates
their covariances, by how each has done on the forecasts whose truth has arrived.

Modules: :mod:`~uav_predict.self_scoring.config` (``SelfScoringConfig``, the settings),
:mod:`~uav_predict.self_scoring.online` (``SelfScoring``, the online state the tracker
steps frame by frame; the method is in its docstring),
:mod:`~uav_predict.self_scoring.recalibration` (its per-camera covariance recalibration),
:mod:`~uav_predict.self_scoring.kernels` (the array kernels both run on),
:mod:`~uav_predict.self_scoring.report` (``CameraScore``, what it measured of itself)
and :mod:`~uav_predict.self_scoring.offline` (the offline replay of tracks through it: the
self-scored ``rnn_mdn`` of ``uav-predict evaluate``). The ROS side reads the predictor's
report in :mod:`uav_predict.ros.self_scoring_reader`.
"""
