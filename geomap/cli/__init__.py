"""The ``geomap`` command line: one dispatcher, one small module per command family.

:data:`COMMANDS` names every command, its module and its one-line help. A module is imported
only when one of its commands runs (``geomap --help`` imports none), and its
``register(subparsers)`` adds its commands with :func:`add_command` and
``parser.set_defaults(func=handler)``; ``handler(args) -> int`` is the exit code. Sub-command
groups use ``add_subparsers(required=True)``; numeric ranges are checked by argparse through
:func:`geomap.cli._values.int_range`, and usage errors are one line too (exit code 2). Expected
user errors -- bad values or files (``ValueError``, which includes ``geomap._io.FileFormatError``) and
file-system errors on the paths given (``OSError``: missing, a directory, read-only, ...) -- are
printed as one line ``geomap: error: ...`` with exit code 2 (``--debug`` shows the traceback).
Anything else (a ``TypeError`` or ``KeyError`` from inside is a bug) keeps its traceback.

Every parser (sub-parsers inherit the class) formats its help with :class:`HelpFormatter`: plain
text (reST markup of docstrings used as descriptions is removed) and every option's default.
"""
from __future__ import annotations

import argparse
import importlib
import re
import sys

__all__ = ["COMMANDS", "HelpFormatter", "add_command", "build_parser", "error_line", "main", "plain_text"]

COMMANDS = {  # command -> (module, one-line help)
    "eval": ("geomap.cli.eval_cmd", "AP_raster / AP_Chamfer of predictions (the public evaluators' numbers)"),
    "data": ("geomap.cli.data_cmd", "ground-truth map frames: Argoverse 2, nuScenes, synthetic; plots"),
    "views": ("geomap.cli.bev_cmd", "synthetic camera images, painted and lifted BEV of a frame (PNGs)"),
    "export3d": ("geomap.cli.bev_cmd", "a frame's map as a 3D glb scene (trimesh)"),
    "train": ("geomap.cli.train_cmd", "train a MapTR/MapVR model from a YAML config"),
    "pretrain": ("geomap.cli.pretrain_cmd", "pretrain a camera config's backbone and neck on PV segmentation "
                                            "and depth (MapTRv2's dense terms)"),
    "predict": ("geomap.cli.train_cmd", "predict map elements with a trained checkpoint"),
    "viz": ("geomap.cli.train_cmd", "draw predictions and ground truth (BEV, cameras) or learning curves"),
}


def add_command(subparsers, name: str, **kwargs) -> argparse.ArgumentParser:
    """``subparsers.add_parser(name, help=<its line in COMMANDS>, **kwargs)``, formatted by
    :class:`HelpFormatter` (whatever ``formatter_class`` is passed)."""
    kwargs["formatter_class"] = HelpFormatter
    return subparsers.add_parser(name, help=COMMANDS[name][1], **kwargs)


_ROLE = re.compile(r":[a-z]+:`~?([^`]+)`")   # :func:`geomap.x` -> geomap.x
_LITERAL = re.compile(r"``([^`]+)``")        # ``geomap eval`` -> geomap eval


def plain_text(text: str | None) -> str | None:
    """``text`` without reST markup: roles (``:func:`x```) and literals (````x````) become ``x``.

    Args:
        text: a help or description text (``None`` passes through).

    Returns:
        The plain text.

    Example:
        >>> plain_text("see :func:`geomap.metrics.ap_raster` and ``geomap eval all F.json``")
        'see geomap.metrics.ap_raster and geomap eval all F.json'
    """
    if text is None:
        return None
    return _LITERAL.sub(r"\1", _ROLE.sub(r"\1", text))


class HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """argparse's help with every meaningful default, as plain text.

    An option's help gets ``(default: X)`` unless its text already names a default or there is
    none to show (``None``, a flag's ``False``, an empty list). A description of several lines keeps its line
    breaks (usage examples); a one-line description is wrapped as usual.
    """

    def _get_help_string(self, action):
        text = plain_text(action.help) or ""
        default = action.default
        if "%(default)" in text or "default" in text.lower() or any(default is v for v in (None, False, argparse.SUPPRESS)) \
                or (isinstance(default, (list, tuple)) and not default):
            return text
        if action.option_strings or action.nargs in (argparse.OPTIONAL, argparse.ZERO_OR_MORE):
            return f"{text} (default: %(default)s)" if text else "default: %(default)s"
        return text

    def _fill_text(self, text, width, indent):
        text = plain_text(text)
        if "\n" in text.strip():
            return "".join(indent + line for line in text.strip("\n").splitlines(keepends=True))
        return super()._fill_text(text, width, indent)


class _Parser(argparse.ArgumentParser):
    """Usage errors in the one-line style of every other error (sub-parsers inherit it), help
    formatted by :class:`HelpFormatter`."""

    def __init__(self, *args, **kwargs):
        kwargs["formatter_class"] = HelpFormatter
        super().__init__(*args, **kwargs)

    def error(self, message):
        self.exit(2, f"geomap: error: {' '.join(message.split())} (see '{self.prog} --help')\n")


def _command_of(argv) -> str | None:
    """The command named in ``argv`` (the first argument that is not an option), if any."""
    for a in argv:
        if not a.startswith("-"):
            return a if a in COMMANDS else None
    return None


def build_parser(command: str | None = "all") -> argparse.ArgumentParser:
    """The parser, with the arguments of ``command``'s module (``"all"``: of every module;
    ``None``: of none, for the command list)."""
    from .. import __version__

    parser = _Parser(
        prog="geomap",
        description="Online HD-map vectorization from the rasterization side (MapVR): evaluate maps "
                    "(AP_raster, AP_Chamfer), build ground truth, render camera views, train and predict.")
    parser.add_argument("--version", action="version", version=f"geomap {__version__}")
    parser.add_argument("--debug", action="store_true", help="show full tracebacks on errors")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    wanted = {m for m, _ in COMMANDS.values()} if command == "all" else \
        {COMMANDS[command][0]} if command in COMMANDS else set()
    registered = set()
    for name, (module, help_) in COMMANDS.items():
        if module in wanted:
            if module not in registered:
                importlib.import_module(module).register(sub)
                registered.add(module)
        else:  # listed in the help; its arguments are added when it runs
            sub.add_parser(name, help=help_, add_help=False)
    return parser


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = build_parser(_command_of(argv))
    try:
        args = parser.parse_args(argv)
    except SystemExit as e:  # --help, --version, usage errors (printed by argparse): the exit code
        return int(e.code or 0)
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
