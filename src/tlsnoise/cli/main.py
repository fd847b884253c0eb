"""Entry point of the ``tlsnoise`` command.

Every verb parses its options, converts units at the edge (mm, arcseconds, degrees -> metres and
radians), calls one library function and prints.  User errors (:class:`TlsnoiseError`), system errors
(``OSError``: an unwritable folder, a full disk, an unreadable file, a closed pipe), exhausted memory
and unreadable JSON print one line ``tlsnoise: error: ...`` and exit with code 2; ``--debug`` shows
the traceback too.  Warnings of the library (:class:`TlsnoiseWarning`) are printed as
``tlsnoise: warning: ...`` after a successful run; numerical RuntimeWarnings of NumPy/SciPy (the
estimates carry flags instead) only with ``--debug``.  SIGTERM and SIGHUP end a run like Ctrl-C
(exit 130), leaving the previous outputs in place.
"""

from __future__ import annotations

import argparse
import os
import sys
import traceback
import warnings
from collections.abc import Sequence

from .._version import __version__
from ..errors import TlsnoiseError, TlsnoiseWarning, one_line
from . import commands

EXIT_USAGE = 2
EXIT_INTERNAL = 3  # an unexpected exception: a bug (1 means 'moved' / 'changed' in deform and change)


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # argparse's own errors: exit 2 with one line
        hint = _did_you_mean(self, message)
        self.exit(EXIT_USAGE, f"tlsnoise: error: {one_line(message)}{hint} (see '{self.prog} --help')\n")


def _option_strings(parser: argparse.ArgumentParser, command: str | None) -> list[str]:
    """The options of ``parser`` and of its subcommand ``command`` (all subcommands' if ``None``)."""
    out = list(parser._option_string_actions)
    for a in parser._actions:
        if isinstance(a, argparse._SubParsersAction):
            for name, sub in a.choices.items():
                if command is None or name == command:
                    out += list(sub._option_string_actions)
    return out


def _did_you_mean(parser: argparse.ArgumentParser, message: str) -> str:
    """``"; did you mean --preset?"`` for an unknown option or an invalid choice close to a known one."""
    import difflib
    import re

    m = re.search(r"invalid choice: '([^']*)' \(choose from (.*)\)", message)
    if m:
        close = difflib.get_close_matches(m.group(1), re.findall(r"'([^']*)'", m.group(2)), n=1, cutoff=0.6)
        return f"; did you mean {close[0]!r}?" if close else ""
    m = re.match(r"unrecognized arguments: (.*)", message)
    if not m:
        return ""
    command = next((a for a in sys.argv[1:] if a in commands.COMMANDS), None)
    known = _option_strings(parser, command)
    hints = []
    for tok in m.group(1).split():
        if tok.startswith("--"):
            close = difflib.get_close_matches(tok.split("=")[0], known, n=1, cutoff=0.75)
            if close:
                hints.append(f"{close[0]} for {tok.split('=')[0]}")
    return f"; did you mean {', '.join(hints)}?" if hints else ""


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="tlsnoise", description="Noise characterisation of terrestrial laser scanners.")
    p.add_argument("--version", action="version", version=f"tlsnoise {__version__}")
    p.add_argument("--debug", action="store_true", help="show tracebacks on errors")
    p.add_argument(
        "--max-memory",
        default=None,
        metavar="SIZE",
        help="largest allocation sized by the input, e.g. 4G, 500M or 25%% (default 25%% of RAM; "
        "also TLSNOISE_MAX_MEMORY)",
    )
    sub = p.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    for name, (register, _) in commands.COMMANDS.items():
        epilog = "examples:\n" + "\n".join(f"  {e}" for e in commands.EXAMPLES.get(name, []))
        register(
            sub.add_parser(
                name,
                help=commands.HELP[name],
                description=commands.HELP[name],
                epilog=epilog,
                formatter_class=argparse.RawDescriptionHelpFormatter,
            )
        )
    return p


# what to do when a command runs out of memory, in the command's own options
MEMORY_REMEDY = {
    "vcm": "a smaller --n",
    "series": "a shorter series (fewer rows in the file)",
    "plan": "fewer or smaller --target panels, or a coarser --preset",
    "simulate": "a smaller panel (--width/--height) or a coarser --preset",
    "campaign": "smaller regions (cols, rows, box) in the campaign file",
    "calibrate": "fewer result files",
    "report": "a smaller analysis (the report reads result.json and lines.csv)",
}
DEFAULT_MEMORY_REMEDY = "a smaller region (--cols/--rows/--box)"


def _describe(exc: BaseException, command: str | None = None) -> str:
    """The one-line message of an error that ends a run (``command`` names the remedy of a
    MemoryError in that command's own options)."""
    if isinstance(exc, TlsnoiseError):
        return str(exc)
    if isinstance(exc, BrokenPipeError):
        # stdout closed early (e.g. piped to head): stop writing to it
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return "the output pipe was closed before everything was written"
    if isinstance(exc, OSError):
        what = exc.strerror or str(exc) or exc.__class__.__name__
        return f"{exc.filename}: {what}" if exc.filename is not None else what
    if isinstance(exc, MemoryError):
        remedy = MEMORY_REMEDY.get(command or "", DEFAULT_MEMORY_REMEDY)
        return f"not enough memory for this input; choose {remedy}"
    return "the input is nested too deeply to be read"


# options whose values may start with "-" (negative numbers): "--box -1:1,..." is read as "--box=-1:1,..."
VALUE_OPTIONS = ("--box", "--lam", "--phi", "--cols", "--rows", "--origin", "--yaw", "--pitch", "--window")


def _join_negative_values(argv: list[str]) -> list[str]:
    out: list[str] = []
    i = 0
    while i < len(argv):
        a = argv[i]
        if (
            a in VALUE_OPTIONS
            and i + 1 < len(argv)
            and argv[i + 1].startswith("-")
            and argv[i + 1][1:2].isdigit()
        ):
            out.append(f"{a}={argv[i + 1]}")
            i += 2
            continue
        out.append(a)
        i += 1
    return out


def main(argv: Sequence[str] | None = None) -> int:
    """The command line.  Called without ``argv`` (the ``tlsnoise`` program) a signal ends the process
    within :data:`~tlsnoise.signals.GRACE_S` seconds, forced if need be; called with ``argv`` from
    Python, the signal handlers are put back on return and the caller's process is never forced."""
    in_process = argv is not None
    argv = _join_negative_values(list(sys.argv[1:] if argv is None else argv))
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return EXIT_USAGE
    args.argv = ["tlsnoise", *argv]
    from .given import explicit_options

    args.given = explicit_options(parser, argv, args.command)
    _, run = commands.COMMANDS[args.command]

    from ..io.transaction import remove_own_temporaries
    from ..signals import install_termination_handler, restore_handlers

    # SIGTERM/SIGHUP/Ctrl-C become an exception so that staged outputs are removed; a watchdog ends
    # the process if unwinding blocks
    old = install_termination_handler(remove_own_temporaries)
    try:
        return _run(args, run)
    finally:
        if in_process:
            restore_handlers(old)


def _broken_by_signal() -> bool:
    """After a termination signal, an exception is the interruption's (a ``KeyboardInterrupt`` that
    broke an extension module's initialisation is an ``ImportError``; a write it cut short an
    ``OSError``): said as interrupted, exit 130."""
    from ..signals import interrupted

    if interrupted():
        print("tlsnoise: interrupted", file=sys.stderr)
        return True
    return False


def _run(args: argparse.Namespace, run) -> int:
    error = None
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            from ..memory import set_budget
            from ..progress import reporting

            set_budget(args.max_memory)
            with reporting(commands.progress_reporter(getattr(args, "quiet", False))):
                code = int(run(args) or 0)
            sys.stdout.flush()
        except KeyboardInterrupt:
            print("tlsnoise: interrupted", file=sys.stderr)
            return 130
        except (TlsnoiseError, OSError, MemoryError, RecursionError) as exc:
            if _broken_by_signal():
                return 130
            if args.debug:
                traceback.print_exc()
            error = _describe(exc, args.command)
        except Exception as exc:
            if _broken_by_signal():
                return 130
            # a bug, not bad input: its own exit code, never 1 (which deform and change use for
            # "moved" and "changed")
            if args.debug:
                traceback.print_exc()
            print(
                f"tlsnoise: internal error in {args.command}: {type(exc).__name__}: {one_line(str(exc))} "
                "(a bug: --debug prints the traceback; please report it)",
                file=sys.stderr,
            )
            return EXIT_INTERNAL
    for w in caught:
        if issubclass(w.category, TlsnoiseWarning):
            if error is None:
                print(f"tlsnoise: warning: {one_line(str(w.message))}", file=sys.stderr)
        elif args.debug:
            print(warnings.formatwarning(w.message, w.category, w.filename, w.lineno), file=sys.stderr)
    if error is not None:
        print(f"tlsnoise: error: {one_line(error)}", file=sys.stderr)
        return EXIT_USAGE
    return code


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
