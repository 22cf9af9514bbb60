"""The ``segtopo`` command line: argv -> the public functions of the stages.

Each subcommand lives in a small module of this package with one function,
``register(subparsers)``, which adds its parser and sets ``func`` (a callable
taking the parsed arguments and returning an exit code). This file only wires
them together and turns user errors into one-line messages with exit code 2.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import os
import sys

from segtopo import __version__
from segtopo._validate import InputError

# subcommand modules, in the order ``segtopo --help`` lists them
_COMMAND_MODULES = ("images", "track", "model", "simulate", "run", "export", "view")


class _Parser(argparse.ArgumentParser):
    """argparse with exit code 2 and a one-line message for unknown options."""

    def error(self, message):  # noqa: D102
        self.exit(2, f"{self.prog}: error: {message} (see '{self.prog} --help')\n")


def build_parser() -> argparse.ArgumentParser:
    """Return the argument parser with every available subcommand registered."""
    parser = _Parser(
        prog="segtopo",
        description="Epithelial tissue topology: segmentation, neighbour counts, CEDH, "
        "tracking, sigma_n, T1 rates, master-equation models, vertex simulations.",
    )
    parser.add_argument("--version", action="version", version=f"segtopo {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    for name in _COMMAND_MODULES:
        try:
            module = importlib.import_module(f"segtopo.cli.{name}")
        except ModuleNotFoundError as exc:  # a subcommand module not written yet
            if exc.name == f"segtopo.cli.{name}":
                continue
            raise
        module.register(sub)
    return parser


def main(argv=None) -> int:
    """Run the command line; return the exit code (0 ok, 1 partial failure, 2 bad input)."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if getattr(args, "func", None) is None:
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except InputError as exc:
        print(f"segtopo {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except FileNotFoundError as exc:
        name = exc.filename or str(exc)
        print(
            f"segtopo {args.command}: error: {name}: no such file or folder; check the path",
            file=sys.stderr,
        )
        return 2
    except KeyboardInterrupt:
        print(f"segtopo {args.command}: interrupted; finished outputs are kept", file=sys.stderr)
        return 130
    except BrokenPipeError:
        return _closed_pipe()


def _closed_pipe() -> int:
    """The reader of our output went away (``segtopo measure ... | head``): stop quietly.

    Further writes (and the interpreter's flush at exit) go to /dev/null instead of
    raising again; the exit code is the shell's for a process ended by SIGPIPE.
    """
    with contextlib.suppress(OSError, ValueError):
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    return 141


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
