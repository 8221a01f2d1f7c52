"""What the `lumo` commands share: the common options and `--set` values."""

from __future__ import annotations

import argparse
import ast

from lumo.errors import SpecError


def common(parser: argparse.ArgumentParser, *, variant: bool = True) -> None:
    """`--variant` (where the command renders) and `--debug`."""
    if variant:
        parser.add_argument("--variant",
                            help="Mitsuba variant (default: $LUMO_VARIANT or llvm_ad_rgb)")
    parser.add_argument("--debug", action="store_true", help="show tracebacks on errors")


def at_least(value, minimum, flag: str):
    """`value` (None: not given) if it is `minimum` or more, else a `SpecError` naming
    the option."""
    if value is not None and value < minimum:
        raise SpecError(f"must be >= {minimum:g}, got {value:g}", field=flag)
    return value


def parse_value(text: str):
    """A `--set` value: a Python literal (number, list, bool) if it is one, else text."""
    try:
        return ast.literal_eval(text)
    except (ValueError, SyntaxError):
        return text


def parse_sets(items: list[str] | None) -> dict:
    """`--set NAME=VALUE` items as a dict."""
    out = {}
    for item in items or []:
        name, sep, value = item.partition("=")
        if not sep or not name:
            raise SpecError(f"--set expects key=value, got {item!r}", field="--set")
        out[name.strip()] = parse_value(value.strip())
    return out
