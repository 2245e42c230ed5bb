"""What every ``rvm2`` command shares: exit codes, the help formatter, ``-v``/``-q`` at any
place of the command line, ``--json`` output and former option names.

This module imports nothing but the standard library: ``rvm2 --help`` builds its parser
from it without loading any part of the project (no PyBullet, OpenCV or numpy).
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable, Sequence
from typing import Any

#: Exit codes, one meaning each (README "Exit codes"; ``rvm2 --help`` lists them).
EXIT_OK = 0  # done
EXIT_NEGATIVE = 1  # a negative result: replay found differences; the user said no at a prompt
EXIT_USAGE = 2  # a usage error: argparse's own code, and :class:`UsageError`
EXIT_FAILURE = 3  # a failure: a refused or vanished port, an unreadable file, a strategy or cell that failed
EXIT_INTERRUPTED = 130  # Ctrl-C or SIGTERM (128 + SIGINT, the shells' convention)

EXIT_CODES_TEXT = ("exit status:\n"
                   "0 done\n"
                   "1 a negative result: replay found differences, a prompt was answered no\n"
                   "2 a usage error\n"
                   "3 a failure: a refused or vanished port, a bad file, a strategy or sweep cell that failed\n"
                   "130 interrupted")

#: The attribute -v and -q count into: +1 per -v, -1 per -q, wherever they stand.
VERBOSITY = "verbosity"


class UsageError(ValueError):
    """A command line that parses but asks for something impossible (two options that
    exclude each other, a missing one of two): exit 2, like argparse's own errors."""


class HelpFormatter(argparse.HelpFormatter):
    """argparse's formatter with two changes: a text's own line breaks are kept (each line
    is wrapped alone: the epilog's lists stay lists), and an option's default is appended
    to its help as ``(default: X)`` unless the help already says it."""

    def _fill_text(self, text: str, width: int, indent: str) -> str:
        return "\n".join(super(HelpFormatter, self)._fill_text(line, width, indent) if line.strip() else ""
                         for line in text.splitlines())

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        if shows_default(action) and "default" not in text:
            text += " (default: %(default)s)"
        return text


def shows_default(action: argparse.Action) -> bool:
    """Whether an option's help should name its default: it takes a value and has one."""
    default = action.default
    return (bool(action.option_strings) and action.nargs != 0 and default is not None
            and default is not argparse.SUPPRESS and default != [] and default != ""
            and not isinstance(action, argparse._AppendAction))


class _Loudness(argparse.Action):
    """``-v`` (+1) or ``-q`` (-1) into :data:`VERBOSITY`."""

    def __call__(self, parser: argparse.ArgumentParser, namespace: argparse.Namespace, values: Any,
                 option_string: str | None = None) -> None:
        setattr(namespace, self.dest, (getattr(namespace, self.dest, None) or 0) + self.const)


def add_loudness(p: argparse.ArgumentParser, *, top: bool) -> None:
    """``-v``/``--verbose`` and ``-q``/``--quiet``. The top parser holds the count (0); a
    subcommand's copy has no default (:data:`argparse.SUPPRESS`), so that it does not reset
    what the words before the subcommand said (:class:`SubCommands` adds the two up)."""
    default = 0 if top else argparse.SUPPRESS
    p.add_argument("-v", "--verbose", dest=VERBOSITY, action=_Loudness, nargs=0, const=1, default=default,
                   help="more log output (-vv: debug); anywhere on the line")
    p.add_argument("-q", "--quiet", dest=VERBOSITY, action=_Loudness, nargs=0, const=-1, default=default,
                   help="less log output: errors only; anywhere on the line")


def _loudness_parent() -> argparse.ArgumentParser:
    parent = argparse.ArgumentParser(add_help=False)
    add_loudness(parent, top=False)
    return parent


class Parser(argparse.ArgumentParser):
    """Every ``rvm2`` parser: the shared formatter, and subcommands that take ``-v``/``-q``."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        kwargs.setdefault("formatter_class", HelpFormatter)
        super().__init__(*args, **kwargs)

    def add_subparsers(self, **kwargs: Any) -> argparse._SubParsersAction:
        kwargs.setdefault("action", SubCommands)
        return super().add_subparsers(**kwargs)


class SubCommands(argparse._SubParsersAction):
    """Subcommands that each take ``-v``/``-q`` (added as a parent), and whose count adds to
    the one before the subcommand: ``rvm2 -v campaign -v`` is ``-vv``."""

    def add_parser(self, name: str, **kwargs: Any) -> argparse.ArgumentParser:
        kwargs["parents"] = [*kwargs.get("parents", ()), _loudness_parent()]
        kwargs.setdefault("formatter_class", HelpFormatter)
        return super().add_parser(name, **kwargs)

    def __call__(self, parser: argparse.ArgumentParser, namespace: argparse.Namespace, values: Any,
                 option_string: str | None = None) -> None:
        before = getattr(namespace, VERBOSITY, 0) or 0
        setattr(namespace, VERBOSITY, 0)  # what the subcommand's -v/-q count, if any, lands here
        super().__call__(parser, namespace, values, option_string)
        setattr(namespace, VERBOSITY, before + (getattr(namespace, VERBOSITY, 0) or 0))


class LazyCommands(SubCommands):
    """The top level's subcommands, declared by name, module and one-line help, and built
    only when used: ``rvm2 --help`` lists them without importing a command's module (the
    modules import PyBullet, OpenCV, numpy), ``rvm2 NAME`` imports NAME's module alone.
    ``choices`` answers ``in`` and iteration from the declarations; asking for its items
    or values builds every command (for tests that walk the whole tree)."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._declared: dict[str, str] = {}  # name -> the module that registers it
        self.choices = _Names(self)

    def declare(self, name: str, module: str, help: str) -> None:
        """Name a subcommand, the module whose ``register(sub)`` adds it, and its help line."""
        self._declared[name] = module
        self._choices_actions.append(self._ChoicesPseudoAction(name, (), help))

    def add_parser(self, name: str, **kwargs: Any) -> argparse.ArgumentParser:
        if name in self._declared:
            kwargs.pop("help", None)  # its help line is the declaration's
            del self._declared[name]
        return super().add_parser(name, **kwargs)

    def load(self, name: str) -> None:
        """Build subcommand ``name`` (and the others its module registers)."""
        module = self._declared.get(name)
        if module is not None:
            import importlib

            importlib.import_module(module).register(self)
            if name in self._declared:
                raise RuntimeError(f"{module}.register did not add the subcommand {name!r} it is declared for")

    def load_all(self) -> dict[str, argparse.ArgumentParser]:
        for name in list(self._declared):
            self.load(name)
        return self._name_parser_map

    def __call__(self, parser: argparse.ArgumentParser, namespace: argparse.Namespace, values: Any,
                 option_string: str | None = None) -> None:
        self.load(values[0])
        super().__call__(parser, namespace, values, option_string)


class _Names:
    """The ``choices`` of :class:`LazyCommands`: every name, built or declared."""

    def __init__(self, action: LazyCommands) -> None:
        self._action = action

    def _names(self) -> list[str]:
        return [*self._action._name_parser_map, *self._action._declared]

    def __contains__(self, name: object) -> bool:
        return name in self._action._name_parser_map or name in self._action._declared

    def __iter__(self):  # type: ignore[no-untyped-def]
        return iter(self._names())

    def __len__(self) -> int:
        return len(self._names())

    def items(self):  # type: ignore[no-untyped-def]
        return self._action.load_all().items()

    def values(self):  # type: ignore[no-untyped-def]
        return self._action.load_all().values()

    def keys(self) -> list[str]:
        return self._names()


def former_names(p: argparse.ArgumentParser | argparse._ArgumentGroup, *names: str, dest: str,
                 action: str = "store", **kwargs: Any) -> None:
    """Accept ``names``, an option's former spellings, for ``dest`` without listing them in
    ``--help`` (README "Renamed options" lists them)."""
    p.add_argument(*names, dest=dest, action=action, help=argparse.SUPPRESS, default=argparse.SUPPRESS, **kwargs)


def add_camera_option(p: argparse.ArgumentParser, help: str, *, former: Sequence[str] = ()) -> None:
    """``--camera SPEC`` (repeatable: camera 1, then camera 2), the one name of a frame
    source in every command; ``former``: names it had before (``--source`` in ``rvm2 vision``)."""
    p.add_argument("--camera", action="append", default=[], metavar="SPEC", help=help)
    if former:
        former_names(p, *former, dest="camera", action="append")


def add_json_option(p: argparse.ArgumentParser, what: str) -> None:
    """``--json``: print ``what`` as one JSON document on standard output instead of text."""
    p.add_argument("--json", action="store_true", help=f"print {what} as JSON on standard output instead of text")


def print_json(doc: Any) -> None:
    """One JSON document on standard output (what ``--json`` prints; tests parse it).
    numpy values become plain numbers and lists, anything else unknown its text."""
    json.dump(doc, sys.stdout, indent=2, default=_plain)
    sys.stdout.write("\n")
    sys.stdout.flush()


def _plain(value: Any) -> Any:
    return value.tolist() if hasattr(value, "tolist") else str(value)


def version_action(get: Callable[[], str]) -> type[argparse.Action]:
    """An argparse action printing ``get()`` (computed when asked, not when the parser is built)."""

    class _Version(argparse.Action):
        def __init__(self, option_strings: Sequence[str], dest: str = argparse.SUPPRESS, **kwargs: Any) -> None:
            super().__init__(option_strings, dest, nargs=0, default=argparse.SUPPRESS, **kwargs)

        def __call__(self, parser: argparse.ArgumentParser, namespace: argparse.Namespace, values: Any,
                     option_string: str | None = None) -> None:
            print(get())
            parser.exit(EXIT_OK)

    return _Version


__all__ = ["EXIT_CODES_TEXT", "EXIT_FAILURE", "EXIT_INTERRUPTED", "EXIT_NEGATIVE", "EXIT_OK", "EXIT_USAGE",
           "HelpFormatter", "LazyCommands", "Parser", "SubCommands", "UsageError", "VERBOSITY", "add_camera_option",
           "add_json_option", "add_loudness", "former_names", "print_json", "shows_default", "version_action"]
