"""Every file that the README, the docs and the committed results name is in the repository: a
markdown link or image (``[text](path)``, ``![alt](path)``, ``<img src="path">``) resolves from the
file that holds it, and a repository path in backticks (`` `benchmarks/results/fit_gap.md` ``) from
the root. A result renamed or a picture left out of a commit then fails here, not in a reader's
browser."""
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
LINK = re.compile(r"\]\(([^)\s]+)\)|<img[^>]*\ssrc=\"([^\"]+)\"")
REPO_PATH = re.compile(r"`((?:benchmarks|docs|configs|geomap|tests)/[A-Za-z0-9_./-]+)`")


def _documents() -> list[Path]:
    return [p for p in [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md")),
                        *sorted((ROOT / "benchmarks" / "results").glob("*.md"))] if p.exists()]


def missing_paths(doc: Path, root: Path = ROOT) -> list[str]:
    """The relative links of ``doc`` that do not resolve from its folder and the backticked
    repository paths that do not resolve from ``root`` (web links and anchors are not checked)."""
    text = doc.read_text()
    out = []
    for target in (a or b for a, b in LINK.findall(text)):
        if target.startswith(("http://", "https://", "mailto:", "#")):
            continue
        if not (doc.parent / target.split("#")[0]).exists():
            out.append(target)
    out += [p for p in REPO_PATH.findall(text) if not (root / p.rstrip(".")).exists()]
    return out


def test_a_missing_link_or_path_is_found(tmp_path):
    (tmp_path / "there.png").write_bytes(b"")
    (tmp_path / "benchmarks").mkdir()
    doc = tmp_path / "doc.md"
    doc.write_text("![ok](there.png) [gone](gone.md) [web](https://example.org) [anchor](#top)\n"
                   '<img src="there.png" width="9"> <img alt="x" src="lost.png">\n'
                   "`benchmarks` `benchmarks/absent.md` and `docs/elsewhere.md`\n")
    assert missing_paths(doc, tmp_path) == ["gone.md", "lost.png", "benchmarks/absent.md", "docs/elsewhere.md"]


@pytest.mark.parametrize("doc", _documents(), ids=lambda p: str(p.relative_to(ROOT)))
def test_every_named_file_exists(doc):
    assert missing_paths(doc) == []
