"""The capd command line: parses words, dispatches to a subcommand module; no work of its own.

Exit statuses: 0 done, 1 a runtime failure, 2 a usage or input error (one line naming the
file and the problem; nothing written).
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys
from collections.abc import Sequence

from capd import __version__
from capd.commands import COMMANDS
from capd.errors import CapdError, ConfigError, InputError, SkeletonError


class _Parser(argparse.ArgumentParser):
    """argparse with usage errors as capd's exit status 2 and one line, not a usage dump."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(2, f"{self.prog}: {message}\n")


def build_parser(commands: Sequence[str] = COMMANDS) -> argparse.ArgumentParser:
    """The parser, with the subcommands ``commands`` (each one's module is imported for it)."""
    parser = _Parser(prog="capd", description="Bridge live motion-capture hardware to OSC, VMC and takes.")
    parser.add_argument("--version", action="version", version=f"capd {__version__}")
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output (-vv for debug)")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    for name in commands:
        importlib.import_module(f"capd.commands.{name}").register(subparsers)
    return parser


def report_input_error(error: InputError) -> None:
    if isinstance(error, ConfigError | SkeletonError):
        for line in error.lines() or [error.path]:
            print(f"capd: {line}", file=sys.stderr)
    else:
        print(f"capd: {error}", file=sys.stderr)


def commands_needed(argv: Sequence[str]) -> Sequence[str]:
    """The subcommands whose modules a command line needs: the one it names, none for a bare
    ``--version``, else all (``--help`` lists them, a typo is answered with their names). A
    command imports only its own module, so ``capd --version`` loads no numerics."""
    words = [w for w in argv if not w.startswith("-")]
    if words and words[0] in COMMANDS:
        return (words[0],)
    if not words and "--version" in argv and "-h" not in argv and "--help" not in argv:
        return ()
    return COMMANDS


def main(argv: Sequence[str] | None = None) -> int:
    words = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser(commands_needed(words))
    args = parser.parse_args(words)
    logging.basicConfig(
        level=(logging.WARNING, logging.INFO, logging.DEBUG)[min(args.verbose, 2)],
        format="%(asctime)s %(name)s %(levelname)s %(message)s",
    )
    if args.command is None:
        parser.print_help(sys.stderr)
        return 2
    try:
        status: int = args.func(args)
    except InputError as error:
        report_input_error(error)
        return error.exit_status
    except CapdError as error:
        print(f"capd: {error}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130
    return status
