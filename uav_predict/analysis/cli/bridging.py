"""``uav-predict bridging``: arguments of :mod:`uav_predict.analysis.bridging`."""

from __future__ import annotations

import argparse
from pathlib import Path

from uav_common.output_checks import check_output_file
from uav_predict.analysis.bridging import bridging_report


def configure_parser(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('data', help='Anti-UAV annotation file or folder, or uav_synth dataset '
                                     'folder')
    parser.add_argument('--model', type=Path, default=None,
                        help='model folder (default: the shipped default model)')
    parser.add_argument('--misses', default='0.2:3',
                        help='detections hidden: RATE, or RATE:MEAN_BURST for bursts '
                             '(default %(default)s)')
    parser.add_argument('--draws', type=int, default=5,
                        help='draws of hidden detections, miss seeds 0 .. N-1 (default '
                             '%(default)s; each replays every frame through both predictors, '
                             'about 2 ms a frame each)')
    parser.add_argument('--largest', type=int, default=6,
                        help='most frames since the last detection reported (default '
                             '%(default)s)')
    parser.add_argument('--csv', type=Path, help='write the table here (CSV)')
    parser.add_argument('--plot', type=Path, help='write the figure here (PNG)')


def run(args: argparse.Namespace) -> int:
    for option, path in (('--csv', args.csv), ('--plot', args.plot)):
        if path:  # before any data is read: a bad output fails at once
            check_output_file(path, option)
    report = bridging_report(args.data, model_dir=args.model, misses=args.misses,
                             draws=args.draws, largest=args.largest)
    print('\n'.join(report.lines()))
    if args.csv:
        report.write_csv(args.csv)
        print(f'wrote {args.csv}')
    if args.plot:
        from uav_predict.analysis.plots import plot_bridging  # matplotlib only for --plot

        plot_bridging(report, args.plot)
        print(f'wrote {args.plot}')
    return 0
