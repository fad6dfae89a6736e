"""File I/O in one place: strict JSON reading, atomic writes, the toolkit frames file.

- :func:`read_json` parses strictly: a duplicate key inside an object is an error, and every
  error names the file (``NaN``/``Infinity`` are parsed; the readers of each layout reject
  them in the fields where they are wrong, naming the field).
- :func:`atomic_path` (and :func:`write_json`, :func:`write_bytes` on top of it) never leaves a
  partial file: the content goes to a temporary file next to the target, moved over it with
  ``os.replace`` once complete. Frames, results, plots, glb scenes and checkpoints use it.
- :func:`read_frames` / :func:`write_frames`: the toolkit frames file (a JSON list of
  ``{"gt", "dt", "sample_token", "ego_pose", "meta"}``), re-exported by ``geomap.data`` and
  ``geomap.metrics`` (as ``load_frames`` / ``save_frames``); :func:`read_frame_list` holds the
  file-level checks that every reader of that layout shares.
- :func:`gc_paused`: reading and building frames runs with the garbage collector paused.
- :class:`FileFormatError`: a file's content is wrong (a ``ValueError`` and a ``TypeError``,
  so that either ``except`` catches it); the message names the file and the field.

>>> import tempfile, os
>>> p = os.path.join(tempfile.mkdtemp(), "x.json")
>>> write_json({"a": [1, 2]}, p); read_json(p)
{'a': [1, 2]}
"""
from __future__ import annotations

import contextlib
import gc
import json
import os
import tempfile
from pathlib import Path
from typing import Any, Iterable, Iterator

__all__ = ["FileFormatError", "gc_paused", "read_json", "atomic_path", "write_json", "write_bytes", "save_figure", "check_not_input",
           "remove_stale_temporaries", "read_table",
           "read_frames", "read_frame_list", "write_frames", "TMP_GLOB"]

TMP_GLOB = ".*.tmp*"  # the temporary files of atomic_path (a crash may leave one behind)


class FileFormatError(ValueError, TypeError):
    """The content of an input file is malformed; the message names the file and the field."""


@contextlib.contextmanager
def gc_paused():
    """Suspend Python's cyclic garbage collector inside the block (back on only if it was on).

    Parsing a large frames file creates millions of lists, and building frames hundreds of
    thousands of objects; none of them can be garbage, but the collector's full passes over
    them while they are created cost several times the parse itself. Usable as a decorator.

    Example:
        >>> import gc
        >>> with gc_paused():
        ...     gc.isenabled()
        False
    """
    was_on = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was_on:
            gc.enable()


class _Strict(Exception):
    pass


def _pairs(pairs):
    d = dict(pairs)
    if len(d) != len(pairs):
        seen = set()
        for k, _ in pairs:
            if k in seen:
                raise _Strict(f"duplicate key {k!r} in an object")
            seen.add(k)
    return d


_DOUBT = object()
_DIGITS_AS_ZERO = bytes.maketrans(b"123456789", b"000000000")


def _loads_fast(raw: bytes) -> Any:
    """``raw`` parsed by orjson (on the 6,019-frame benchmark file 2.1 s of CPU against the strict
    :mod:`json` parse's 4.2 s, 2.9 s with the checks below; measured on a loaded machine), or
    ``_DOUBT`` wherever the result might differ from the strict :mod:`json` parse's: orjson missing
    or refusing the text (``NaN``, ...; :mod:`json` then decides and words the error), a backslash
    in the text, a run of 19 digits (orjson reads integers beyond 64 bits as floats), or a
    duplicate key (orjson keeps the last one silently).

    Without a backslash every ``"`` delimits a string and strings hold their characters as they
    are, so the colons of the text are its strings' colons plus one per key; orjson's dump of the
    value keeps the strings, so it has fewer colons exactly when a duplicate key was dropped."""
    try:
        import orjson
    except ImportError:  # pragma: no cover - a dependency; kept optional for vendored installs
        return _DOUBT
    if b"\\" in raw or raw.translate(_DIGITS_AS_ZERO).find(b"0" * 19) >= 0:
        return _DOUBT
    try:
        value = orjson.loads(raw)
        same_keys = orjson.dumps(value).count(b":") == raw.count(b":")
    except (orjson.JSONDecodeError, orjson.JSONEncodeError):
        return _DOUBT
    return value if same_keys else _DOUBT


def read_json(path, what: str = "JSON file") -> Any:
    """Parse the JSON file at ``path`` strictly.

    Args:
        path: file path.
        what: what the file is, for the error message (e.g. ``"frames file"``).

    Returns:
        The parsed JSON value.

    Raises:
        FileNotFoundError: ``"<what> not found: <path>"`` when there is no such file.
        FileFormatError: ``"<path>: not valid JSON (...)"`` for undecodable or malformed
            content, or a duplicate key inside an object.

    Example:
        >>> read_json("/no/such/file.json", "frames file")
        Traceback (most recent call last):
        ...
        FileNotFoundError: frames file not found: /no/such/file.json
    """
    return _parse_json(path, what)[0]


def _parse_json(path, what: str) -> tuple[Any, bytes]:
    """:func:`read_json`'s value and the file's raw bytes."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"{what} not found: {path}")
    if not path.is_file():
        raise FileFormatError(f"{path}: expected a {what}, got a directory or special file")
    raw = path.read_bytes()
    try:
        with gc_paused():  # millions of new lists: the collector's passes would cost more than the parse
            fast = _loads_fast(raw)
            return (json.loads(raw, object_pairs_hook=_pairs) if fast is _DOUBT else fast), raw
    except (json.JSONDecodeError, UnicodeDecodeError, _Strict, RecursionError) as e:
        raise FileFormatError(f"{path}: not valid JSON ({e})") from None


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OSError):  # another user's live process (or no way to tell): keep its file
        return True
    return True


STALE_AFTER_S = 3600.0
"""A temporary file whose name holds no process id (an older layout) is stale after this long."""


def remove_stale_temporaries(path) -> list[Path]:
    """Remove the temporary files that interrupted atomic writes of ``path`` left beside it.

    A temporary file of :func:`atomic_path` is named ``.<name>.<pid>.<random>.tmp<suffix>``; it
    is stale when its process is gone (a crash, a ``kill -9``). Files of the older layout
    (``.<name>.<random>.tmp<suffix>``, no process id) are stale after :data:`STALE_AFTER_S`
    seconds. Temporary files of other targets and of live writers are kept.

    Args:
        path: the target file.

    Returns:
        The files removed.

    Example:
        >>> import tempfile, os
        >>> d = tempfile.mkdtemp(); stale = os.path.join(d, ".a.json.999999999.x1.tmp.json")
        >>> _ = open(stale, "w")
        >>> [p.name for p in remove_stale_temporaries(os.path.join(d, "a.json"))], os.listdir(d)
        (['.a.json.999999999.x1.tmp.json'], [])
    """
    import glob
    import time

    path = Path(path)
    if not path.parent.is_dir():
        return []
    removed = []
    now = time.time()
    for name in glob.glob(glob.escape(str(path.parent / f".{path.name}.")) + "*.tmp" + glob.escape(path.suffix)):
        p = Path(name)
        middle = p.name[len(path.name) + 2:-len(".tmp" + path.suffix)]
        pid = middle.split(".", 1)[0] if "." in middle else None
        try:
            stale = (not _pid_alive(int(pid))) if pid is not None and pid.isdigit() else \
                now - p.stat().st_mtime > STALE_AFTER_S
            if stale and p.is_file():
                p.unlink()
                removed.append(p)
        except OSError:  # gone meanwhile, or not ours to remove
            continue
    return removed


def _as_target_error(e: OSError, tmp: Path, path: Path) -> OSError:
    """An error about the hidden temporary file, told about the target the user named."""
    f = None if e.filename is None else Path(str(e.filename))
    ours = f is None or f in (tmp, path.parent) or (f.parent == path.parent and f.name.startswith(f".{path.name}."))
    return type(e)(e.errno, e.strerror or str(e), str(path)) if ours else e


@contextlib.contextmanager
def atomic_path(path) -> Iterator[Path]:
    """A temporary path to write ``path``'s content to; moved over ``path`` on success.

    The temporary file sits in the target's folder (created if needed) and keeps its suffix
    (writers that pick the format by extension still work); its name holds the writer's
    process id, and the stale temporary files of the same target (a crash or ``kill -9``
    during an earlier write) are removed first (:func:`remove_stale_temporaries`). On any
    error it is removed and the target is left as it was; a file-system error names the
    target, not the temporary file.

    Args:
        path: the final file.

    Yields:
        The temporary ``Path`` to write.

    Example:
        >>> import tempfile, os
        >>> p = os.path.join(tempfile.mkdtemp(), "a.txt")
        >>> with atomic_path(p) as tmp:
        ...     _ = tmp.write_text("done")
        >>> open(p).read(), os.listdir(os.path.dirname(p))
        ('done', ['a.txt'])
    """
    path = Path(path)
    if path.is_dir():
        raise IsADirectoryError(f"{path}: is a directory (expected a file path)")
    path.parent.mkdir(parents=True, exist_ok=True)
    remove_stale_temporaries(path)
    try:
        fd, name = tempfile.mkstemp(prefix=f".{path.name}.{os.getpid()}.", suffix=".tmp" + path.suffix,
                                    dir=path.parent)
    except OSError as e:
        raise _as_target_error(e, path.parent, path) from None
    os.close(fd)
    tmp = Path(name)
    try:
        yield tmp
        mask = os.umask(0)
        os.umask(mask)
        os.chmod(tmp, 0o666 & ~mask)  # as a plain open() would create it (mkstemp makes 0600)
        os.replace(tmp, path)
    except BaseException as e:
        with contextlib.suppress(OSError):
            tmp.unlink()
        if isinstance(e, OSError):
            raise _as_target_error(e, tmp, path) from None
        raise


def write_bytes(data: bytes, path) -> Path:
    """Write ``data`` to ``path`` atomically; returns the path.

    Example:
        >>> import tempfile, os
        >>> p = write_bytes(b"ab", os.path.join(tempfile.mkdtemp(), "b.bin")); p.read_bytes()
        b'ab'
    """
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)
    return Path(path)


def save_figure(fig, path, **savefig_kwargs) -> Path:
    """``fig.savefig`` atomically (the format follows ``path``'s suffix); returns the path.

    Example:
        >>> import tempfile, os, matplotlib
        >>> matplotlib.use("Agg")
        >>> import matplotlib.pyplot as plt
        >>> fig = plt.figure(); p = save_figure(fig, os.path.join(tempfile.mkdtemp(), "f.png")); plt.close(fig)
        >>> p.read_bytes()[:4]
        b'\\x89PNG'
    """
    with atomic_path(path) as tmp:
        fig.savefig(str(tmp), **savefig_kwargs)
    return Path(path)


def _json_default(o):
    import numpy as np

    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.floating, np.integer, np.bool_)):
        return o.item()
    raise TypeError(f"not JSON serializable: {type(o).__name__}")


def write_json(obj, path) -> None:
    """Write ``obj`` as JSON atomically (numpy arrays and scalars are converted).

    Non-finite floats are refused (they are not JSON). The folder is created.

    Args:
        obj: JSON-serializable object.
        path: the file to write.

    Example:
        >>> import tempfile, os
        >>> write_json({"x": float("nan")}, os.path.join(tempfile.mkdtemp(), "n.json"))
        Traceback (most recent call last):
        ...
        ValueError: ...: refusing to write a non-finite number (not valid JSON): ...
    """
    try:
        text = json.dumps(obj, default=_json_default, allow_nan=False)
    except ValueError as e:  # NaN / inf
        raise ValueError(f"{path}: refusing to write a non-finite number (not valid JSON): {e}") from None
    write_bytes(text.encode(), path)


def _inside(p: Path, folder: Path) -> bool:
    try:
        p.relative_to(folder)
        return True
    except ValueError:
        return False


def check_not_input(out, inputs: Iterable = (), what: str = "--out", *, folders: Iterable = ()) -> None:
    """Refuse an output path that is an input file or lies inside a folder read as input.

    The one guard of every command that writes: nothing it writes may land on a file it reads
    (``inputs``) or anywhere inside a dataset folder it reads (``folders``: an Argoverse 2 log,
    a nuScenes root), whatever the spelling (relative, ``..``, symbolic links). An output
    folder (``geomap train``'s ``out_dir``) is checked the same way.

    Args:
        out: the output path (``None``: nothing to check).
        inputs: the input files (``None`` entries ignored).
        what: the option name, for the message.
        folders: the input folders (``None`` entries ignored).

    Raises:
        ValueError: naming ``what``, the output and the input it would overwrite.

    Example:
        >>> check_not_input("a.json", ["./a.json"])
        Traceback (most recent call last):
        ...
        ValueError: --out: a.json is also an input file (refusing to overwrite it; write elsewhere)
        >>> check_not_input("log/frames.json", folders=["log"])
        Traceback (most recent call last):
        ...
        ValueError: --out: log/frames.json is inside the input folder log (refusing to write into a dataset; write elsewhere)
    """
    if out is None:
        return
    o = Path(out)
    ro = o.resolve()
    for i in inputs:
        if i is None:
            continue
        i = Path(i)
        same = ro == i.resolve()
        if not same and o.exists() and i.exists():
            with contextlib.suppress(OSError):
                same = os.path.samefile(o, i)
        if same:
            raise ValueError(f"{what}: {out} is also an input file (refusing to overwrite it; write elsewhere)")
    for f in folders:
        if f is None:
            continue
        rf = Path(f).resolve()
        if _inside(ro, rf) or _inside(o.absolute(), Path(f).absolute()):
            raise ValueError(f"{what}: {out} is inside the input folder {f} (refusing to write into a dataset; "
                             f"write elsewhere)")


def read_table(path, columns: Iterable[str], *, numeric: Iterable[str] = (), what: str = "table") -> dict:
    """Read the ``columns`` of a feather (``.feather``/``.arrow``) or parquet file, checked.

    The one reader of every table geomap reads (Argoverse 2 calibration, poses, scenarios,
    LiDAR sweeps): each failure names the file; a missing column is named with the columns
    found; ``numeric`` columns must hold finite numbers (the first bad row is named).

    Args:
        path: the file; its suffix picks the format (``.parquet``, else feather).
        columns: the columns wanted.
        numeric: those of ``columns`` that must be finite numbers.
        what: what the file is, for the "not found" message.

    Returns:
        ``{column: numpy array}`` in the order of ``columns``.

    Raises:
        FileNotFoundError: no such file.
        FileFormatError: not a readable table, a missing column, a non-numeric or non-finite value.

    Example:
        >>> import tempfile, os, pyarrow as pa, pyarrow.feather as feather
        >>> p = os.path.join(tempfile.mkdtemp(), "t.feather")
        >>> feather.write_feather(pa.table({"a": [1.0, 2.0]}), p)
        >>> read_table(p, ["a"])["a"].tolist()
        [1.0, 2.0]
        >>> read_table(p, ["a", "fx_px"])
        Traceback (most recent call last):
        ...
        geomap._io.FileFormatError: ...t.feather: missing column(s) ['fx_px'] (found ['a'])
    """
    import numpy as np
    import pyarrow as pa
    import pyarrow.feather as feather
    import pyarrow.parquet as pq

    path = Path(path)
    columns, numeric = list(columns), set(numeric)
    if not path.is_file():
        raise FileNotFoundError(f"{what} not found: {path}")
    fmt = "parquet" if path.suffix == ".parquet" else "feather"
    try:
        table = pq.read_table(str(path)) if fmt == "parquet" else feather.read_table(str(path))
    except (pa.ArrowException, OSError, ValueError) as e:
        raise FileFormatError(f"{path}: not a readable {fmt} file ({' '.join(str(e).split())[:200]})") from None
    missing = [c for c in columns if c not in table.column_names]
    if missing:
        raise FileFormatError(f"{path}: missing column(s) {missing} (found {table.column_names})")
    out = {}
    for c in columns:
        try:
            a = np.asarray(table.column(c).to_numpy(zero_copy_only=False))
        except (pa.ArrowException, ValueError) as e:
            raise FileFormatError(f"{path}, column {c!r}: cannot be read ({e})") from None
        if c in numeric:
            if a.dtype.kind not in "iuf":
                raise FileFormatError(f"{path}, column {c!r}: expected numbers, got {a.dtype}")
            bad = np.flatnonzero(~np.isfinite(a)) if a.dtype.kind == "f" else ()
            if len(bad):
                raise FileFormatError(f"{path}, column {c!r}: expected finite numbers, got {a[bad[0]]} in row {bad[0]}")
        out[c] = a
    return out


@gc_paused()  # building hundreds of thousands of elements: no collector passes meanwhile
def read_frames(path, *, allow_empty: bool = False) -> list:
    """Read a toolkit frames file: a JSON list of ``{"gt": [...], "dt": [...]}`` (or ``{"frames": [...]}``).

    Every frame needs ``gt`` and ``dt`` (``[]`` for ground truth only); sample tokens, when
    given, must be unique.

    Args:
        path: the file.
        allow_empty: accept a file with no frames (default: an error).

    Returns:
        The list of :class:`geomap.data.MapFrame`, in file order.

    Raises:
        FileNotFoundError: no such file.
        FileFormatError: malformed content (the message names the file, frame, instance and field).

    Example:
        >>> import tempfile, os
        >>> from geomap.data import synthetic_frame
        >>> p = os.path.join(tempfile.mkdtemp(), "frames.json")
        >>> write_frames([synthetic_frame(0)], p)
        1
        >>> read_frames(p)[0].sample_token
        'synthetic_0'
    """
    from .data.elements import MapFrame

    def build(d, i, raw):
        f = MapFrame.from_toolkit(d, i)
        return f, f.sample_token

    return read_frame_list(path, build, allow_empty=allow_empty)


def read_frame_list(path, build, *, allow_empty: bool = False, build_all=None) -> list:
    """The file-level checks of a toolkit frames file, each frame made by ``build``.

    The file is a JSON list of frames (or ``{"frames": [...]}``), not empty unless
    ``allow_empty``; every frame has ``gt`` and ``dt``; sample tokens are unique.

    Args:
        path: the file.
        build: ``build(d, i, raw) -> (frame, sample_token)`` for frame dict ``d`` at index ``i``
            (``raw``: the file's bytes); its ``TypeError``/``ValueError`` become
            :class:`FileFormatError` naming the file.
        allow_empty: accept a file with no frames.
        build_all: optional ``build_all(frames, raw) -> list | None``, tried on the whole list of
            frame dicts first: a list (one frame per dict, each with ``.token``) replaces
            ``build`` (the file-level checks still run, in the same order); ``None`` leaves it to
            ``build``.

    Returns:
        The frames ``build`` (or ``build_all``) made, in file order.

    Example:
        >>> import tempfile, os
        >>> p = os.path.join(tempfile.mkdtemp(), "f.json")
        >>> write_json({"frames": [{"gt": [], "dt": [], "sample_token": "a"}]}, p)
        >>> read_frame_list(p, lambda d, i, raw: (i, d.get("sample_token")))
        [0]
    """
    data, raw = _parse_json(path, "frames file")
    if isinstance(data, dict) and set(data) == {"frames"}:
        data = data["frames"]
    if not isinstance(data, list):
        raise FileFormatError(f"{path}: expected a list of frames {{\"gt\": [...], \"dt\": [...]}}, "
                              f"got {type(data).__name__}")
    if not data and not allow_empty:
        raise FileFormatError(f"{path}: no frames (an empty list)")
    made = build_all(data, raw) if build_all is not None else None
    out, tokens = [], {}
    for i, d in enumerate(data):
        try:
            if isinstance(d, dict) and ("gt" not in d or "dt" not in d):
                raise ValueError(f"frame {i}: missing field '{'gt' if 'gt' not in d else 'dt'}'")
            f, tok = (made[i], made[i].token) if made is not None else build(d, i, raw)
        except (TypeError, ValueError) as e:
            raise FileFormatError(f"{path}: {e}") from None
        if tok is not None:
            if tok in tokens:
                raise FileFormatError(f"{path}: frame {i}, field 'sample_token': {tok!r} is also "
                                      f"frame {tokens[tok]}'s (tokens must be unique)")
            tokens[tok] = i
        out.append(f)
    return out


def write_frames(frames: Iterable, path) -> int:
    """Write frames atomically in the toolkit layout (readable by the public AP_raster toolkit).

    Args:
        frames: iterable of :class:`geomap.data.MapFrame` (or toolkit dicts).
        path: the file to write; its folder is created.

    Returns:
        The number of frames written.
    """
    from .data.elements import MapFrame

    rows = []
    for i, f in enumerate(frames):
        if isinstance(f, dict):
            f = MapFrame.from_toolkit(f, i)
        elif not isinstance(f, MapFrame):
            raise TypeError(f"frames[{i}]: expected a MapFrame or a toolkit dict, got {type(f).__name__}")
        rows.append(f.to_toolkit())
    write_json(rows, path)
    return len(rows)
