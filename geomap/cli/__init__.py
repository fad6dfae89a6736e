"""The ``geomap`` command line: one dispatcher, one small module per command family.

Each module in :data:`COMMAND_MODULES` defines ``register(subparsers)``, which adds its
sub-commands with ``parser.set_defaults(func=handler)``; ``handler(args) -> int`` is the exit
code. Expected user errors -- bad values or files (``ValueError``, which includes
``geomap._io.FileFormatError``) and file-system errors on the paths given (``OSError``: missing,
a directory, read-only, ...) -- are printed as one line ``geomap: error: ...`` with exit code 2
(``--debug`` shows the traceback). Anything else (a ``TypeError`` or ``KeyError`` from inside is
a bug) keeps its traceback.
"""
from __future__ import annotations

import argparse
import importlib
import sys

COMMAND_MODULES = (
    "geomap.cli.eval_cmd",    # geomap eval raster|chamfer|all
    "geomap.cli.data_cmd",    # geomap data av2|synthetic|nuscenes|show
    "geomap.cli.bev_cmd",     # geomap views, geomap export3d
    "geomap.cli.train_cmd",   # geomap train, predict, viz
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="geomap",
        description="Online HD-map vectorization from the rasterization side (MapVR): evaluate maps "
                    "(AP_raster, AP_Chamfer), build ground truth, render camera views, train and predict.")
    parser.add_argument("--debug", action="store_true", help="show full tracebacks on errors")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMAND_MODULES:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as e:  # a command family not built yet
            if e.name != name:
                raise
            continue
        module.register(sub)
    return parser


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except (ValueError, OSError) as e:
        if args.debug:
            raise
        print(f"geomap: error: {error_line(e)}", file=sys.stderr)
        return 2


def error_line(e: BaseException) -> str:
    """One line for an expected error: ``OSError`` as ``<path>: <reason>``, newlines folded.

    Example:
        >>> error_line(PermissionError(13, "Permission denied", "/ro/x.json"))
        '/ro/x.json: Permission denied'
    """
    if isinstance(e, OSError) and e.strerror and e.filename is not None:
        msg = f"{e.filename}: {e.strerror}"
    else:
        msg = str(e) or type(e).__name__
    return " ".join(part.strip() for part in msg.splitlines() if part.strip())


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
