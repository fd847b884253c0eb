"""Which options the user gave on the command line (not left at their defaults), so that a command
can refuse the options it would not use instead of ignoring them."""

from __future__ import annotations

import argparse
from collections.abc import Iterable

__all__ = ["explicit_options", "refuse_unused"]

_NOT_GIVEN = object()


def explicit_options(parser: argparse.ArgumentParser, argv: list[str], command: str) -> dict[str, str]:
    """``{destination: option name}`` of ``command``'s options that ``argv`` gives (also when given at
    their default value): ``argv`` parsed once more with every default of the command replaced by a
    marker."""
    sub = next(a.choices[command] for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    saved = [(a, a.default) for a in sub._actions if a.default is not argparse.SUPPRESS]
    # actions that add to their default (append, count) start from None: given when no longer None
    adding = (argparse._AppendAction, argparse._AppendConstAction, argparse._CountAction)
    marker = {a.dest: None if isinstance(a, adding) else _NOT_GIVEN for a, _ in saved}
    try:
        for a, _ in saved:
            a.default = marker[a.dest]
        ns = parser.parse_args(argv)
    finally:
        for a, d in saved:
            a.default = d
    names = {a.dest: (a.option_strings[0] if a.option_strings else a.dest) for a, _ in saved}
    return {k: names[k] for k, v in vars(ns).items() if k in names and v is not marker[k]}


def refuse_unused(args: argparse.Namespace, used: Iterable[str], what: str, field: str) -> None:
    """Refuse the options the user gave (``args.given``, set by :func:`tlsnoise.cli.main.main`)
    whose destinations ``used`` does not hold: one line naming them and saying that ``what`` does not
    use them."""
    from ..errors import TlsnoiseError

    keep = set(used)
    unused = [name for dest, name in getattr(args, "given", {}).items() if dest not in keep]
    if unused:
        raise TlsnoiseError(
            f"{what} does not use {', '.join(unused)}: leave {'it' if len(unused) == 1 else 'them'} out",
            field=field,
        )
