"""Command-line interface: ``eht-vp <command> ...``.

Each sub-command lives in its own module with a ``register(subparsers)`` function that adds
its parser and sets ``func`` (called with the parsed args; returns an exit code). The CLI
calls the same core functions as the napari widgets.
"""

from __future__ import annotations

import argparse
import errno
import importlib
import sys

from .. import __version__
from ..core.errors import EHTError
from ._errors import cli_message

#: sub-command modules, in the order they are listed by ``eht-vp --help``
COMMAND_MODULES = ("demo", "synth", "track", "batch", "movie", "simulate", "fit", "himces", "xlsx")


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The ``eht-vp`` parser; ``only``: register just that sub-command (its module alone is
    imported, so that ``eht-vp track`` does not pay for the imports of ``eht-vp himces``)."""
    parser = argparse.ArgumentParser(
        prog="eht-vp",
        description="Virtual-particle tracking, pillar force and a closed-loop mechanical model for EHT videos.",
    )
    parser.add_argument("--version", action="version", version=f"napari-eht-vp {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMAND_MODULES if only is None else (only,):
        importlib.import_module(f"{__name__}.{name}").register(sub)
    for cmd in sub.choices.values():  # errors name the flags of the sub-command that ran
        cmd.set_defaults(cli_parser=cmd)
    return parser


def main(argv=None) -> int:
    """Run ``eht-vp``; returns the exit code.

    0 success; 2 a problem with the user's input (bad file, flag or data: one line naming it
    and the fix, no traceback; also argparse's usage errors; unreadable files); 1 a full disk
    or failing device, or an internal error (then with the traceback, to report it); 130
    interrupted (Ctrl-C; quietly, nothing half-written is left).
    """
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = build_parser(argv[0] if argv and argv[0] in COMMAND_MODULES else None)
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    prog = f"eht-vp {args.command}"
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print(f"\n{prog}: interrupted", file=sys.stderr)
        return 130
    except EHTError as exc:
        print(f"{prog}: error: {cli_message(exc, getattr(args, 'cli_parser', None))}", file=sys.stderr)
        return 2
    except OSError as exc:  # unreadable input (2) or a full disk / failing device (1)
        where = f" ({exc.filename})" if getattr(exc, "filename", None) else ""
        print(f"{prog}: error: {exc.strerror or exc}{where}", file=sys.stderr)
        return 1 if exc.errno in (errno.ENOSPC, errno.EDQUOT, errno.EIO) else 2
    except Exception:  # a bug: say so, with the traceback to report
        import traceback

        print(f"{prog}: internal error (please report it with the lines below):", file=sys.stderr)
        traceback.print_exc()
        return 1


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
