"""The capd command line: parses words, dispatches to a subcommand module; no work of its own.

Exit statuses: 0 done, 1 a runtime failure, 2 a usage or input error (one line naming the
file and the problem; nothing written), 130 Ctrl-C, 141 (128 + SIGPIPE, as a shell reports
``yes | head``) when the reader of capd's output went away (``capd takes | head``): quietly.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import select
import signal
import sys
import threading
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
    parser.add_argument("--debug", action="store_true", help="show the traceback of an unexpected error")
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output (-vv for debug)")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    for name in commands:
        importlib.import_module(f"capd.commands.{name}").register(subparsers)
    return parser


def report_input_error(error: InputError) -> None:
    if isinstance(error, ConfigError | SkeletonError):
        for line in error.lines() or [error.path]:
            print(f"capd: {printable(line)}", file=sys.stderr)
    else:
        print(f"capd: {printable(str(error))}", file=sys.stderr)


def printable(text: str) -> str:
    """``text`` on one line with nothing a terminal would act on: a message quoting a hostile
    file (a C3D parameter's name, a take's device) cannot break lines or send escape sequences."""
    if text.isprintable():
        return text
    return "".join(c if c.isprintable() else repr(c)[1:-1] for c in text)


class OneLineFormatter(logging.Formatter):
    """Log records on one line each: a logged exception (ours or a library's, such as zeroconf's
    when a multicast send fails) shows as its type and message, its traceback only with --debug."""

    def __init__(self, fmt: str, debug: bool) -> None:
        super().__init__(fmt)
        self.debug = debug

    def format(self, record: logging.LogRecord) -> str:
        if self.debug or not record.exc_info:
            return super().format(record)
        error = record.exc_info[1]
        quiet = logging.makeLogRecord({**record.__dict__, "exc_info": None, "exc_text": None, "stack_info": None})
        return f"{super().format(quiet)} ({_describe(error)})"


_FILE_ARGUMENTS = ("input", "take", "config", "amc", "asf", "sdf", "output", "path")


def _files(args: argparse.Namespace) -> str:
    """The files a command was given, for the one-line report of a failure capd did not expect."""
    named = [str(getattr(args, key)) for key in _FILE_ARGUMENTS if isinstance(getattr(args, key, None), str)]
    return f" on {', '.join(named)}" if named else ""


class ThreadCrashes:
    """Worker threads that ended on an exception: each is reported on one line and asks the command
    to stop (its SIGTERM handler), and the command then exits 1 rather than 0."""

    def __init__(self, debug: bool) -> None:
        self.crashed: list[str] = []
        self.debug = debug
        self._previous = threading.excepthook

    def __enter__(self) -> ThreadCrashes:
        threading.excepthook = self._hook
        return self

    def __exit__(self, *exc: object) -> None:
        threading.excepthook = self._previous

    def _hook(self, crash: threading.ExceptHookArgs) -> None:
        name = crash.thread.name if crash.thread is not None else "a thread"
        self.crashed.append(name)
        if self.debug:
            self._previous(crash)
        print(f"capd: {name} stopped on an unexpected {printable(_describe(crash.exc_value))}", file=sys.stderr)
        if callable(signal.getsignal(signal.SIGTERM)):
            signal.raise_signal(signal.SIGTERM)


def _describe(error: BaseException | None) -> str:
    if error is None:
        return "error"
    text = str(error).splitlines()[0] if str(error) else ""
    return f"{type(error).__name__}{': ' + text if text else ''}"


OUTPUT_CLOSED_STATUS = 128 + signal.SIGPIPE


def main(argv: Sequence[str] | None = None) -> int:
    """Run one command; Ctrl-C at any moment (while modules still load, too) ends it with 130, and
    standard output's reader going away with 141, quietly."""
    try:
        status = _run(argv)
        sys.stdout.flush()  # a short output meets a closed pipe here, not in the interpreter's exit
        return status
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:  # standard output's: ``_run`` reports any other as a failure
        # Nothing more can reach the reader; the interpreter's own flush at exit must not fail again.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return OUTPUT_CLOSED_STATUS


def stdout_closed() -> bool:
    """Whether standard output is a pipe (or socket) whose reader has gone: a broken pipe
    elsewhere (a helper program capd feeds) is a failure to report, not this."""
    try:
        poller = select.poll()
        poller.register(sys.stdout.fileno(), select.POLLOUT)
        return any(events & (select.POLLERR | select.POLLHUP) for _, events in poller.poll(0))
    except (OSError, ValueError):
        return False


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


def _run(argv: Sequence[str] | None) -> int:
    words = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser(commands_needed(words))
    args = parser.parse_args(words)
    handler = logging.StreamHandler()
    handler.setFormatter(OneLineFormatter("%(asctime)s %(name)s %(levelname)s %(message)s", debug=args.debug))
    logging.basicConfig(level=(logging.WARNING, logging.INFO, logging.DEBUG)[min(args.verbose, 2)], handlers=[handler])
    if args.command is None:
        parser.print_help(sys.stderr)
        return 2
    with ThreadCrashes(args.debug) as threads:
        try:
            status: int = args.func(args)
        except InputError as error:
            report_input_error(error)
            return error.exit_status
        except CapdError as error:
            print(f"capd: {printable(str(error))}", file=sys.stderr)
            return 1
        except KeyboardInterrupt:
            return 130
        except Exception as error:  # the safety net: a case no reader foresaw still gets one line
            if args.debug or (isinstance(error, BrokenPipeError) and stdout_closed()):
                raise
            print(
                f"capd {args.command}{printable(_files(args))}: unexpected {printable(_describe(error))} "
                "(a bug in capd: --debug shows where)",
                file=sys.stderr,
            )
            return 1
    if threads.crashed and status == 0:
        return 1
    return status
