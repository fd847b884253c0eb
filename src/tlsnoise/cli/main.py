"""Entry point of the ``tlsnoise`` command.

Every verb parses its options, converts units at the edge (mm, arcseconds, degrees -> metres and
radians), calls one library function and prints.  User errors (:class:`TlsnoiseError`) print one line
``tlsnoise: error: ...`` and exit with code 2; ``--debug`` shows the traceback instead.
"""

from __future__ import annotations

import argparse
import signal
import sys
import traceback
from collections.abc import Sequence

from .._version import __version__
from ..errors import TlsnoiseError
from . import commands

EXIT_USAGE = 2


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # argparse's own errors: exit 2 with one line
        self.print_usage(sys.stderr)
        self.exit(EXIT_USAGE, f"tlsnoise: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="tlsnoise", description="Noise characterisation of terrestrial laser scanners.")
    p.add_argument("--version", action="version", version=f"tlsnoise {__version__}")
    p.add_argument("--debug", action="store_true", help="show tracebacks on errors")
    sub = p.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    for name, (register, _) in commands.COMMANDS.items():
        register(sub.add_parser(name, help=commands.HELP[name], description=commands.HELP[name]))
    return p


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return EXIT_USAGE
    args.argv = ["tlsnoise", *argv]
    _, run = commands.COMMANDS[args.command]

    def _terminate(signum: int, _frame: object) -> None:
        # turn SIGTERM into an exception so that atomic writes remove their temporary files
        raise KeyboardInterrupt(f"signal {signum}")

    signal.signal(signal.SIGTERM, _terminate)
    try:
        return int(run(args) or 0)
    except TlsnoiseError as exc:
        if args.debug:
            traceback.print_exc()
        print(f"tlsnoise: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("tlsnoise: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
