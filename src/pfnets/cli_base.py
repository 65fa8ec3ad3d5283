"""The ``pfnets`` command's building blocks: its parser class (one-line errors naming the
flag), the flag helpers every subcommand uses, and the rewording of a library error with
the command's flag names. :mod:`pfnets.cli` and :mod:`pfnets.cli_robot` build on them."""

from __future__ import annotations

import argparse
from collections.abc import Mapping
from typing import Any

from pfnets import cli_flags as flags

__all__ = ["Parser", "option", "model_flag", "common", "given", "with_flag"]


class Parser(argparse.ArgumentParser):
    """Argument errors as one line naming the flag (no usage dump), exit status 2. Each
    parser records its flags (``dest`` -> flag) and puts them and its name into the
    namespace it parses: :func:`main` names the flag of a value a library error names."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        self.flags: dict[str, str] = {}  # before super(): it adds --help
        super().__init__(*args, **kwargs)
        self.set_defaults(command_prog=self.prog, command_flags=self.flags)

    def add_argument(self, *args: Any, **kwargs: Any) -> argparse.Action:
        action = super().add_argument(*args, **kwargs)
        if action.option_strings:
            self.flags[action.dest] = action.option_strings[0]
        return action

    # argparse types error() as NoReturn; exit() never returns either, the stub says None.
    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(2, f"{self.prog}: error: {message}\n")


def option(
    parser: argparse.ArgumentParser,
    flag: str,
    help: str,
    shown: Any = None,
    names: flags.Owned | None = None,
    **kwargs: Any,
) -> argparse.Action:
    """A flag, "not given" (None) unless ``kwargs`` say otherwise. Its help says ``shown``
    (its default: a :class:`~pfnets.cli_flags.Shown` or ``"%(default)s"``) where it says
    `` {default}``, else at its end; with ``names``, the values it takes (both are read
    when help is shown)."""
    if names is not None:
        kwargs.update(choices=names, metavar=flag.lstrip("-").upper().replace("-", "_"))
        help += "; one of %(choices)s"
    text = shown if isinstance(shown, str) else "%(shown)s"  # a Shown: read when help is shown
    said = "" if shown is None else f" (default {text})"
    help = help.replace(" {default}", said) if "{default}" in help else help + said
    action = parser.add_argument(flag, help=help, **kwargs)
    action.shown = shown  # type: ignore[attr-defined]  # argparse reads %(shown)s from it
    return action


def model_flag(parser: argparse.ArgumentParser, what: str, shipped: flags.Owned,
                built: flags.Owned | None = None, **kwargs: Any) -> None:  # fmt: skip
    """``--model``: ``what`` it takes (``%(built)s``: the kinds used as built it takes),
    then the ``shipped`` models it takes."""
    action = option(parser, "--model", f"{what} {{default}}; shipped: %(shipped)s", **kwargs)
    action.shipped, action.built = shipped, built  # type: ignore[attr-defined]


def common(parser: argparse.ArgumentParser, overrides: str = "", json: str = "one line of "
            "JSON", quiet: bool = True) -> None:  # fmt: skip
    """``--json``, ``--quiet`` (with ``quiet``) and the ``key=value`` items (with help)."""
    parser.add_argument("--json", action="store_true", help=json)
    if quiet:
        parser.add_argument("--quiet", action="store_true", help="no progress bar")
    if overrides:
        parser.add_argument("overrides", nargs="*", metavar="key=value", help=overrides)


def given(args: argparse.Namespace, *names: str) -> dict[str, Any]:
    """The flags among ``names`` that were given, by name (a flag not given, None, leaves
    the library's default), ``off`` as None and lists as tuples."""
    given = {k: v for k, v in vars(args).items() if k in names and v is not None}
    return {k: None if v is flags.OFF else tuple(v) if isinstance(v, list) else v
            for k, v in given.items()}  # fmt: skip


def with_flag(message: str, flag_of: Mapping[str, str]) -> str:
    """The first line of a library error, the field names it begins with (``particles:``,
    ``sigma_t, sigma_r_deg:``) replaced by the command's flags of those names."""
    first = (message.splitlines() or [""])[0].removeprefix("config: ")
    names, sep, rest = first.partition(": ")
    fields = names.split(", ")
    if not sep or not any(f in flag_of for f in fields):
        return first
    return f"argument {', '.join(flag_of.get(f, f) for f in fields)}: {rest}"
