"""Diagnostics of trajectory data and predictors; each is a ``uav-predict`` subcommand.

Cores (numpy / scipy; no argparse, no matplotlib, no printing):

- :mod:`~uav_predict.analysis.prototypes`: alignment and learned motion prototypes;
- :mod:`~uav_predict.analysis.trajectory_stats`: per-frame speed, acceleration, turning and
  track-length distributions and their divergences;
- :mod:`~uav_predict.analysis.diversity`: prototype analysis and sim-to-real comparison of
  trajectory sets (``uav-predict diversity``);
- :mod:`~uav_predict.analysis.ratio_ci`: FDE ratio of two predictors with a block-bootstrap
  interval (``uav-predict ratio-ci``);
- :mod:`~uav_predict.analysis.cv_ceiling`: how far a tuned constant-velocity filter or a linear
  map could beat the default filter (``uav-predict cv-ceiling``);
- :mod:`~uav_predict.analysis.persistence`: how much of the constant-velocity forecast comes
  true (``uav-predict persistence``);
- :mod:`~uav_predict.analysis.ratios`: FDE ratios from evaluation runs' ``metrics.csv``
  (``uav-predict ratios``).

:mod:`~uav_predict.analysis.plots` draws the figures (matplotlib, imported when one is drawn);
:mod:`uav_predict.analysis.cli` holds one module per subcommand that parses and calls.
"""
