"""The ``uav-predict`` subcommands' command lines: one module per subcommand, each only parsing
and calling its core (the ``configure_parser`` / ``run`` protocol of :mod:`uav_common.cli`).

The diagnostics' command lines are in :mod:`uav_predict.analysis.cli`.
"""
