"""``egoreg``: the command line. Each subcommand group lives in its own module here and
exposes ``register(subparsers)``; its handler gets the parsed args and returns an exit code.

Errors that are the user's (bad paths, corrupt images, a wrong map) are raised as
``CliError`` / ``InputError`` / ``MapError`` and printed as one line with exit status 2,
never as a traceback; so are the machine's refusals (``OSError``: a read-only folder, a full
disk), with the path and the system's reason (``-v`` adds the traceback). Output piped into a
reader that stops early (``egoreg map info MAP | head -1``) ends quietly with status 141, as
a process killed by SIGPIPE would.
"""
from __future__ import annotations

import argparse
import importlib
import logging
import sys

# subcommand modules, in --help order
_COMMANDS = ["demo", "synth", "map", "register", "eval", "match", "bench", "pruning", "bag"]


class CliError(Exception):
    """A user-facing error: printed as one line, exit status 2."""


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="egoreg",
        description="Egocentric video registration against a prebuilt 3D model, by day and by night.")
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    parser.add_argument("-q", "--quiet", action="store_true", help="warnings and errors only")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in _COMMANDS:
        try:
            mod = importlib.import_module(f"{__name__}.{name}")
        except ModuleNotFoundError as exc:
            if exc.name == f"{__name__}.{name}":
                continue  # subcommand not part of this build
            raise
        mod.register(sub)
    return parser


def user_errors() -> tuple:
    from ..io.cameras import CamerasFileError
    from ..io.files import InputError
    from ..map.format import MapError
    return (CliError, InputError, CamerasFileError, MapError, FileNotFoundError)


def _quiet_colmap(verbose: bool) -> None:
    """COLMAP logs every step at INFO through glog; keep its warnings and errors only.

    Through glog's environment variable, read when pycolmap is first imported: importing
    pycolmap here would also install glog's signal handlers in commands that never use it
    (``bag play`` must exit cleanly on SIGTERM)."""
    import os
    os.environ.setdefault("GLOG_minloglevel", "0" if verbose else "1")


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    level = logging.DEBUG if args.verbose else logging.WARNING if args.quiet else logging.INFO
    logging.basicConfig(level=level, format="%(asctime)s %(levelname)s %(name)s: %(message)s",
                        datefmt="%H:%M:%S")
    logging.getLogger("faiss").setLevel(logging.WARNING)  # its loader logs every CPU-feature probe
    _quiet_colmap(args.verbose)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        rc = int(args.func(args) or 0)
        sys.stdout.flush()    # inside the try: a reader gone is seen here, not at exit
        return rc
    except BrokenPipeError:
        return _broken_pipe()
    except user_errors() as exc:
        print(f"egoreg {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:   # permissions, disk full, a folder where a file was expected ...
        logging.getLogger(__name__).debug("OSError", exc_info=True)
        where = f": {exc.filename}" if exc.filename else ""
        print(f"egoreg {args.command}: error: {exc.strerror or exc}{where}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"egoreg {args.command}: interrupted", file=sys.stderr)
        return 130


def _broken_pipe() -> int:
    """stdout's reader went away: point stdout at /dev/null so the interpreter's final flush
    does not raise again, and exit as SIGPIPE would."""
    import os
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError):
        pass
    return 141


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
