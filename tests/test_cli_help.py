"""Every ``geomap`` help is plain text and shows the defaults of its options."""
import argparse

import pytest

from geomap.cli import HelpFormatter, build_parser, plain_text


def _parsers(parser, prog=()):
    """(name, parser) of every command and sub-command, depth first."""
    yield " ".join(prog) or "geomap", parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield from _parsers(sub, prog + (name,))


PARSERS = dict(_parsers(build_parser("all")))


def test_plain_text_removes_rest_markup():
    assert plain_text("``geomap eval all F.json``: :func:`geomap.metrics.ap_raster`, "
                      ":class:`~geomap.Canvas`") == "geomap eval all F.json: geomap.metrics.ap_raster, geomap.Canvas"
    assert plain_text("no markup, `one tick` stays") == "no markup, `one tick` stays"


def test_every_command_is_listed():
    assert {"eval", "eval raster", "eval chamfer", "eval all", "data", "data synthetic", "data show",
            "views", "export3d", "train", "predict", "viz"} <= set(PARSERS)


@pytest.mark.parametrize("name", sorted(PARSERS))
def test_help_is_plain_text_with_defaults(name):
    parser = PARSERS[name]
    text = parser.format_help()
    assert "``" not in text and ":func:" not in text and ":class:" not in text, text
    assert parser.formatter_class is HelpFormatter
    for action in parser._actions:
        if not action.option_strings or action.help in (None, argparse.SUPPRESS):
            continue
        d = action.default
        if d is None or d is False or d is argparse.SUPPRESS or (isinstance(d, (list, tuple)) and not d):
            continue
        line = parser.formatter_class(parser.prog)._get_help_string(action) % {"default": d}
        assert "default" in line.lower(), f"{name} {action.option_strings[0]}: no default in {line!r}"


def test_viz_score_default_shown():
    text = " ".join(PARSERS["viz"].format_help().split())
    assert "--score SCORE draw predictions scoring at least this (default: 0.3)" in text
