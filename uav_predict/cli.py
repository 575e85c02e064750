"""The ``uav-predict`` command line: one subcommand per module, in :mod:`uav_predict.commands`
and, for the diagnostics, :mod:`uav_predict.analysis.cli`; dispatched by :mod:`uav_common.cli`."""

from __future__ import annotations

import sys
from collections.abc import Sequence

from uav_common.cli import dispatch

SUBCOMMANDS = {
    'train': ('uav_predict.commands.train', 'train the LSTM-MDN on a synthetic dataset'),
    'evaluate': ('uav_predict.commands.evaluate', 'score every predictor on real annotations'),
    'experts': ('uav_predict.commands.experts',
                'group trained models into experts that self-scoring weighs online'),
    'convert-anti-uav': ('uav_predict.commands.convert_anti_uav',
                         'Anti-UAV annotations to rosbag2 (mcap)'),
    # the diagnostics (uav_predict.analysis), each through its module in analysis/cli/
    'diversity': ('uav_predict.analysis.cli.diversity',
                  'alignment + prototype analysis of trajectories'),
    'ratio-ci': ('uav_predict.analysis.cli.ratio_ci',
                 'FDE ratio of two predictors with a block-bootstrap confidence interval'),
    'cv-ceiling': ('uav_predict.analysis.cli.cv_ceiling',
                   'how far a tuned constant-velocity filter could beat the default one'),
    'persistence': ('uav_predict.analysis.cli.persistence',
                    'how much of the constant-velocity forecast comes true'),
    'bridging': ('uav_predict.analysis.cli.bridging',
                 'where to search while detections are missed: the search error by frames '
                 'since the last detection'),
    'ratios': ('uav_predict.analysis.cli.ratios',
               'FDE ratios (model / reference) from the metrics.csv of evaluation runs'),
}


def main(argv: Sequence[str] | None = None) -> int:
    return dispatch(argv, SUBCOMMANDS, 'uav-predict')


if __name__ == '__main__':
    sys.exit(main())
