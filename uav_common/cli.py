"""The dispatcher of the project's command lines (``uav-synth``, ``uav-predict``): one
subcommand per module, each with its own arguments.

The subcommand modules (:mod:`uav_synth.commands`, :mod:`uav_predict.commands`,
:mod:`uav_predict.analysis.cli`) only parse arguments and call the cores. Each offers
``configure_parser(parser)`` and ``run(args) -> int``; this module only dispatches, and turns
the project's own errors (:class:`uav_common.errors.UavTrajError`), and any ``OSError`` (a full
disk, an I/O error), into one clear line and exit code 2. A closed stdout (``| head``) ends
the command quietly with exit code 1.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import sys
from collections.abc import Sequence

from uav_common.errors import UavTrajError


def build_parser(subcommands: dict[str, tuple[str, str]], prog: str, *,
                 only: str | None = None) -> argparse.ArgumentParser:
    """An argparse parser with one subparser per subcommand module.

    Args:
        subcommands: ``name -> (module, help)``.
        prog: Program name for usage lines.
        only: Import just this subcommand's module (the others get an empty subparser):
            the modules pull in torch, matplotlib, rosbags ..., which would cost every
            command seconds of start-up for modules it never runs.
    """
    parser = argparse.ArgumentParser(prog=prog)
    parser.add_argument('-v', '--verbose', action='store_true', help='debug logging')
    sub = parser.add_subparsers(dest='command', required=True)
    for name, (module_name, help_text) in subcommands.items():
        subparser = sub.add_parser(name, help=help_text, description=help_text)
        if only is None or name == only:
            module = importlib.import_module(module_name)
            module.configure_parser(subparser)
            subparser.set_defaults(_run=module.run)
    return parser


def _chosen(argv: Sequence[str], subcommands: dict[str, tuple[str, str]]) -> str | None:
    """The subcommand ``argv`` names (the first word that is one), or None."""
    return next((word for word in argv if word in subcommands), None)


def _os_error(exc: OSError) -> str:
    """``exc`` in one line: what failed and, when it says so, on which file."""
    what = exc.strerror or str(exc) or type(exc).__name__
    if exc.filename is None:
        return what
    return f'{what}: {os.fsdecode(exc.filename)!r}' if exc.filename2 is None else \
        f'{what}: {os.fsdecode(exc.filename)!r} -> {os.fsdecode(exc.filename2)!r}'


def dispatch(argv: Sequence[str] | None, subcommands: dict[str, tuple[str, str]], prog: str,
             errors: tuple[type[BaseException], ...] = (UavTrajError,)) -> int:
    """Parse ``argv``, run the chosen subcommand, report expected errors in one line."""
    words = list(sys.argv[1:] if argv is None else argv)
    args = build_parser(subcommands, prog, only=_chosen(words, subcommands)).parse_args(words)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO,
                        format='%(levelname)s %(name)s: %(message)s')
    try:
        code = int(args._run(args) or 0)
        if sys.stdout is not None:  # (None when started with stdout closed)
            sys.stdout.flush()  # here, where a closed stdout (EPIPE) is caught below
        return code
    except BrokenPipeError:
        # The reader of stdout went away (``| head -1``): the Python docs' recipe. Point stdout
        # at devnull, so that the flush at exit does not raise again, and exit quietly.
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 1
    except errors as exc:
        print(f'{prog} {args.command}: error: {exc}', file=sys.stderr)
        return 2
    except OSError as exc:
        # A failure of the system (a full disk, an I/O error) that no check could foresee:
        # one line too, the traceback only with --verbose.
        logging.getLogger(__name__).debug('%s %s failed', prog, args.command, exc_info=True)
        print(f'{prog} {args.command}: error: {_os_error(exc)}', file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f'{prog} {args.command}: interrupted', file=sys.stderr)
        return 130
