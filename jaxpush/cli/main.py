"""``jaxpush``: the command line. Each group of verbs lives in its own module and registers
its sub-commands with a ``check`` (usage errors, before any work) and a ``func`` (the work)."""

from __future__ import annotations

import sys

from jaxpush.cli import calibrate, demo, live, logs, vision
from jaxpush.cli._common import Parser, with_one_line_errors

DESCRIPTION = ("Estimate the pose of a pushed object from touch and vision. "
               "Run 'jaxpush COMMAND --help' for a command's options. No command writes over one of its "
               "inputs, and an existing output is replaced only by a complete new one.")

GROUPS = (demo, logs, calibrate, vision, live)


def parser() -> Parser:
    """The whole command line's parser: every group's sub-commands, each with ``check`` and ``func`` defaults."""
    top = Parser(prog="jaxpush", description=DESCRIPTION)
    sub = top.add_subparsers(dest="command", required=True, metavar="command")
    for group in GROUPS:
        group.add_commands(sub)
    for command in sub.choices.values():  # a check reports its errors on its own command's usage line
        command.set_defaults(command_parser=command)
    return top


def main(argv=None) -> int:
    """Run the ``jaxpush`` command line (``argv`` defaults to ``sys.argv[1:]``); returns the exit status.

    Usage errors (unknown command or option, an unknown shape or surface, a number out of
    range, a missing input, an output that cannot be written) print one line,
    ``jaxpush: error: ...``, to stderr and raise ``SystemExit(2)``, before any simulation or
    estimation starts and without writing output files. Data errors found while working (a
    faulty or unreadable log) print one line and return 2.
    """
    args = parser().parse_args(argv)
    args.check(args.command_parser, args)
    return with_one_line_errors(args.func, args)


if __name__ == "__main__":
    sys.exit(main())
