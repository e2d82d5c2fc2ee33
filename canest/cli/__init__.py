"""The ``canest`` command line: one small module per command, each a thin call into the library.

A command module defines ``register(subparsers)``, which adds its parser and sets
``func=run`` on it. Add new modules to ``COMMANDS``. A command line naming a command builds that
command's parser alone (anything else, e.g. ``canest --help``, builds them all), so a command
module imports only the standard library and light canest modules at its top; what its command
runs (the pipeline, python-can, mcap, numpy, pydantic, rich) it imports inside ``run``
(``tests/test_startup_imports.py`` checks it).
"""
from __future__ import annotations

import argparse
import importlib
import logging
import sys

from ..errors import CanestError

COMMANDS = ["decode", "inspect", "monitor", "replay", "run", "status", "simulate", "crlb", "plot",
            "friction_map", "recover"]
_MODULES = {m.replace("_", "-"): m for m in COMMANDS}     # command name -> module (friction-map)


def _named_command(argv: list[str] | None) -> str | None:
    """The command ``argv`` names, when only ``-v`` options come before it; else None."""
    for arg in argv or ():
        if arg in _MODULES:
            return _MODULES[arg]
        if not (arg.startswith("-v") and set(arg[1:]) == {"v"}) and arg != "--verbose":
            return None
    return None


def build_parser(argv: list[str] | None = None) -> argparse.ArgumentParser:
    """The parser of every command, or of the one the command line ``argv`` names (which
    parses ``argv`` as the whole parser does)."""
    from .. import __version__

    p = argparse.ArgumentParser(prog="canest", description="CAN signals in, vehicle state and "
                                "parameter estimates out (Albinsson 2015 methods).")
    p.add_argument("--version", action="version", version=f"canest {__version__}")
    p.add_argument("-v", "--verbose", action="count", default=0, help="more log output (-vv: debug)")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    named = _named_command(argv)
    for name in COMMANDS if named is None else [named]:
        importlib.import_module(f".{name}", __name__).register(sub)
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser(sys.argv[1:] if argv is None else argv)
    args = parser.parse_args(argv)
    level = logging.WARNING - 10 * min(args.verbose, 2)
    logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s")
    # cantools warns about every duplicate name in third-party DBCs; only show that with -vv
    logging.getLogger("cantools").setLevel(logging.DEBUG if args.verbose >= 2 else logging.ERROR)
    try:
        rc = args.func(args)
    except CanestError as e:
        print(f"canest {args.command}: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"canest {args.command}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        return 0
    return int(rc or 0)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
