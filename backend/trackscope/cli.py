"""Command line entry point ``trackscope``.

Each subcommand lives in ``trackscope.commands.<module>`` and exposes
``add_parser(subparsers)``; the parser it registers sets ``func`` via
``set_defaults(func=...)``. The function returns an exit code.
"""

from __future__ import annotations

import argparse
import importlib
import sys

#: Subcommand modules, in the order they appear in ``--help``.
COMMAND_MODULES = (
    "simulate",
    "analyze",
    "calibrate",
    "validate",
    "observability",
    "bench",
    "serve",
    "worker",
    "user",
    "apikey",
    "reanalyze",
    "report",
    "alert",
    "fuse",
)


def build_parser(commands: tuple[str, ...] | None = None) -> argparse.ArgumentParser:
    """The top-level parser with the subcommands ``commands`` (default: all).

    A command module that cannot be imported is an error, never silently left out.
    """
    parser = argparse.ArgumentParser(
        prog="trackscope",
        description="Track geometry from in-service train accelerations and angular rates.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMAND_MODULES if commands is None else commands:
        importlib.import_module(f"trackscope.commands.{name}").add_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run the command line; returns the process exit code.

    Only the module of the command given is imported (each imports what it needs at its top), so that
    ``trackscope validate`` does not load the web service nor ``trackscope serve`` the simulator; a
    listing (``trackscope``, ``trackscope --help``) imports every command module.
    """
    argv = sys.argv[1:] if argv is None else list(argv)
    first = next((a for a in argv if not a.startswith("-")), None)
    parser = build_parser((first,) if first in COMMAND_MODULES else None)
    # A subcommand that forwards its options to another module's parser sets
    # ``forward_args=True``; for every other one unknown options are an error, as usual.
    args, extra = parser.parse_known_args(argv)
    if extra and not getattr(args, "forward_args", False):
        parser.error(f"unrecognized arguments: {' '.join(extra)}")
    args.extra_args = extra
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
