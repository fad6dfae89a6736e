"""The orjson fast path of the strict JSON parse: the same value as :mod:`json`, or a doubt."""
import json
import math

import pytest
from hypothesis import given, settings, strategies as st

from geomap._io import _DOUBT, _loads_fast, read_json, FileFormatError

pytest.importorskip("orjson")

_keys = st.text(alphabet=st.characters(blacklist_categories=("Cs",)), max_size=6)
_scalars = (st.none() | st.booleans() | st.integers(-2 ** 70, 2 ** 70) | st.text(max_size=8)
            | st.floats(allow_nan=True, allow_infinity=True))
_docs = st.recursive(_scalars, lambda kids: st.lists(kids, max_size=4) | st.dictionaries(_keys, kids, max_size=4),
                     max_leaves=25)


def _same(a, b):
    """Equal values of equal types, NaN equal to NaN (json parses NaN; the fast path must not differ)."""
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a):
        return math.isnan(b)
    if type(a) is not type(b):
        return False
    if isinstance(a, dict):
        return list(a) == list(b) and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, list):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    return a == b


@settings(max_examples=300, deadline=None)
@given(_docs, st.sampled_from([(",", ":"), (", ", ": "), (",", " : "), (",\n", ":\t")]), st.booleans())
def test_fast_parse_is_json_or_doubt(doc, separators, ascii_only):
    raw = json.dumps(doc, separators=separators, ensure_ascii=ascii_only).encode()
    fast = _loads_fast(raw)
    assert fast is _DOUBT or _same(fast, json.loads(raw))


@pytest.mark.parametrize("raw", [
    b'{"a": 1, "a": 2}', b'{"a":1,"a":2}', b'[{"gt":[],"dt":[],"gt":[]}]', b'{"a" : 1, "a" : 2}',
    b'{"x": {"b": 1, "b": 1}}', b'{"a:b": 1, "a:b": "x:y"}', b'[{"k": ":"}, {"q": 1, "q": {}}]', b'{"a\\u0022": 1}', b'[NaN]', b'[Infinity]', b'[1e999]',
    b'[123456789012345678901234567890]', b'[1, 2',
])
def test_doubtful_texts_go_to_json(raw):
    assert _loads_fast(raw) is _DOUBT


def test_plain_frames_text_takes_the_fast_path():
    raw = b'[{"gt":[{"class":0,"pts":[[0,0],[1.5,-2e-3]]}],"dt":[],"sample_token":"t:1"}]'
    assert _loads_fast(raw) == json.loads(raw)


def test_read_json_still_refuses_duplicates_and_parses_nan(tmp_path):
    p = tmp_path / "d.json"
    p.write_bytes(b'{"a":1,"a":2}')
    with pytest.raises(FileFormatError, match="duplicate key 'a'"):
        read_json(p)
    p.write_bytes(b'{"a":[NaN, 1]}')
    v = read_json(p)["a"]
    assert math.isnan(v[0]) and v[1] == 1
