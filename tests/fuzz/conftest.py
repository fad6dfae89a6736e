"""Corruptions of valid input files and the contract every CLI run must keep.

A corruption is drawn with hypothesis (``data.draw``) from one of:

- bytes: truncate the file, or flip a few bytes;
- structure (JSON/YAML/table layouts): delete a field or list item, retype a value (string,
  null, bool, number, list, object), put NaN / inf / a huge number in, duplicate a list item or
  an object key, empty a container;
- benign: the same content written differently (indentation, key order), whose run must give
  the same result as the clean file.

:func:`check_run` calls ``geomap.cli.main`` in process and asserts the contract: exit 0, or
exit 2 with one stderr line ``geomap: error: ...`` naming the corrupted file (and, for a
corrupted field, that field or a parent); never an escaping exception (a traceback), never a
partial output file, never a changed input file.
"""
from __future__ import annotations

import json
import math
import os
from pathlib import Path

from hypothesis import HealthCheck, settings
from hypothesis import strategies as st

# GEOMAP_FUZZ_EXAMPLES=500 for a long hunt; the default keeps the suite's run short
FUZZ = settings(max_examples=int(os.environ.get("GEOMAP_FUZZ_EXAMPLES", "12")), deadline=None, derandomize=True,
                database=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large,
                                       HealthCheck.function_scoped_fixture])

RETYPES = ["x", "0.5", None, True, 7, -1, [], {}, [1, "a"], {"k": 1}]
NUMBERS = [math.nan, math.inf, -math.inf, 1e300, -1e300, 1e12, 10 ** 30, 0, -0.0]
BYTE_OPS = ("truncate", "flip")
TREE_OPS = ("delete", "retype", "number", "duplicate", "empty", "dup_key")


class Pairs(list):
    """An object written with possibly repeated keys (a list of ``(key, value)``)."""


def dumps(obj) -> str:
    """JSON text of ``obj`` (NaN/Infinity written as Python's json does; :class:`Pairs` kept)."""
    if isinstance(obj, Pairs):
        return "{" + ", ".join(f"{json.dumps(str(k))}: {dumps(v)}" for k, v in obj) + "}"
    if isinstance(obj, dict):
        return "{" + ", ".join(f"{json.dumps(str(k))}: {dumps(v)}" for k, v in obj.items()) + "}"
    if isinstance(obj, list):
        return "[" + ", ".join(dumps(v) for v in obj) + "]"
    return json.dumps(obj)


def paths(obj, prefix=(), limit=4000):
    """Every node's path (tuple of keys / indices), breadth first, at most ``limit``."""
    out, todo = [], [(prefix, obj)]
    while todo and len(out) < limit:
        p, node = todo.pop(0)
        out.append(p)
        items = node.items() if isinstance(node, dict) else enumerate(node) if isinstance(node, list) else ()
        todo.extend((p + (k,), v) for k, v in items)
    return out


def get(obj, path):
    for k in path:
        obj = obj[k]
    return obj


def mutate_tree(data, obj):
    """Draw a structural corruption of the parsed document ``obj``: ``(new_obj, path, op)``.

    The result may contain :class:`Pairs` (write it with :func:`dumps`)."""
    import copy

    op = data.draw(st.sampled_from(TREE_OPS), label="op")
    nodes = paths(obj)
    if op in ("empty", "dup_key", "duplicate"):
        want = (dict,) if op == "dup_key" else (list,) if op == "duplicate" else (dict, list)
        nodes = [p for p in nodes if isinstance(get(obj, p), want) and get(obj, p)] or nodes
    elif op != "retype":
        nodes = [p for p in nodes if p] or nodes
    path = data.draw(st.sampled_from(nodes), label="path")
    new = copy.deepcopy(obj)
    if not path:  # the document itself
        return (data.draw(st.sampled_from(RETYPES[:5] + [[], {}]), label="doc"), path, op)
    parent, key = get(new, path[:-1]), path[-1]
    node = parent[key]
    if op == "delete":
        del parent[key]
    elif op == "retype":
        parent[key] = data.draw(st.sampled_from([v for v in RETYPES if type(v) is not type(node)]), label="value")
    elif op == "number":
        parent[key] = data.draw(st.sampled_from(NUMBERS), label="number")
    elif op == "duplicate" and isinstance(node, list) and node:
        node.insert(0, copy.deepcopy(node[-1]))
    elif op == "empty":
        parent[key] = type(node)() if isinstance(node, (dict, list)) else ""
    elif op == "dup_key" and isinstance(node, dict) and node:
        k0 = next(iter(node))
        parent[key] = Pairs(list(node.items()) + [(k0, data.draw(st.sampled_from(RETYPES), label="dup"))])
    else:
        parent[key] = None
    return new, path, op


def mutate_bytes(data, raw: bytes):
    op = data.draw(st.sampled_from(BYTE_OPS), label="op")
    if not raw:
        return raw, op
    pos = data.draw(st.integers(0, len(raw) - 1), label="pos")
    if op == "truncate":
        return raw[:pos], op
    b = bytearray(raw)
    for k in range(data.draw(st.integers(1, 3), label="nflip")):
        b[(pos + 7919 * k) % len(b)] ^= data.draw(st.integers(1, 255), label="xor")
    return bytes(b), op


def run_cli(argv):
    """``geomap ARGV`` in process: (exit code, stderr text). Exceptions other than SystemExit escape."""
    import contextlib
    import io

    from geomap.cli import main

    err, out = io.StringIO(), io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(out):
        try:
            rc = main([str(a) for a in argv])
        except SystemExit as e:  # argparse
            rc = e.code
    return rc, err.getvalue()


def error_lines(stderr: str) -> list[str]:
    return [ln for ln in stderr.splitlines() if ln.startswith("geomap: error:")]


def _no_constant(name):
    raise AssertionError(f"{name} written into a JSON output")


def check_run(argv, *, inputs, outputs, corrupted: Path, path=None, op=None):
    """Run and assert the contract (see the module docstring); returns the exit code."""
    before = {p: p.read_bytes() for p in inputs}
    rc, stderr = run_cli(argv)
    for p, b in before.items():
        assert p.read_bytes() == b, f"input {p} changed"
    leftovers = [q for o in outputs for q in o.parent.glob(".*.tmp*")]
    assert not leftovers, f"temporary files left: {leftovers}"
    if rc == 0:
        for o in outputs:
            if o.suffix == ".json" and o.exists():  # valid JSON: no NaN / Infinity written
                json.loads(o.read_text(), parse_constant=_no_constant)
        return rc
    assert rc == 2, (rc, stderr)
    lines = error_lines(stderr)
    assert len(lines) == 1 and "Traceback" not in stderr, stderr
    line = lines[0]
    assert corrupted.name in line, f"the message does not name the file {corrupted.name}: {line}"
    if path and op in ("delete", "retype", "number", "empty"):
        names = [str(k) for k in path if isinstance(k, str)]
        idx = [str(k) for k in path if isinstance(k, int)]
        assert any(n in line for n in names[-3:] + idx[-2:]) or not (names or idx), \
            f"the message names no field of {path}: {line}"
    for o in outputs:
        assert not o.exists(), f"partial output {o} after an error"
    return rc
