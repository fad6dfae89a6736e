"""Every ```python block of README.md and docs/*.md runs as printed: each alone, in a fresh
namespace, with the repository root as the working directory, so that a broken example fails
the suite.

A block that needs data absent from this machine declares it on a comment line of its own,
``# needs: PATH`` (relative to the repository root, or absolute); the block is skipped with that
reason when the path does not exist. No other block may be skipped. A block may write files
only where git ignores them (``runs/``): the checkout's status is the same after it.
"""
import os
import re
import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
_FENCE = re.compile(r"^```python[ \t]*\n(.*?)^```", flags=re.S | re.M)
_NEEDS = re.compile(r"^#\s*needs:\s*(\S+)", flags=re.M)


def python_blocks(text: str) -> list[tuple[int, str]]:
    """The ```python blocks of a Markdown text.

    Args:
        text: Markdown source.

    Returns:
        ``(line, code)`` per block, ``line`` the 1-based line of the opening fence.

    Example:
        >>> python_blocks("a\\n```python\\nx = 1\\n```\\n")
        [(2, 'x = 1\\n')]
    """
    return [(text.count("\n", 0, m.start()) + 1, m.group(1)) for m in _FENCE.finditer(text)]


def _git_status() -> str | None:
    if shutil.which("git") is None or not (ROOT / ".git").exists():
        return None
    done = subprocess.run(["git", "status", "--porcelain", "--untracked-files=all"], cwd=ROOT,
                          capture_output=True, text=True)
    return done.stdout if done.returncode == 0 else None


def _documents() -> list[Path]:
    return [p for p in [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))] if p.exists()]


def _cases():
    cases = []
    for doc in _documents():
        for line, code in python_blocks(doc.read_text()):
            name = f"{doc.relative_to(ROOT)}:{line}"
            cases.append(pytest.param(doc, line, code, id=name))
    return cases


def test_python_blocks_parsed():
    """The finder sees every block: as many as there are python fences."""
    text = "x\n```python\na = 1\n```\n```bash\nls\n```\n```python\nb = 2\n\nc = 3\n```\n"
    assert python_blocks(text) == [(2, "a = 1\n"), (8, "b = 2\n\nc = 3\n")]
    for doc in _documents():
        fences = len(re.findall(r"^```python[ \t]*$", doc.read_text(), flags=re.M))
        assert len(python_blocks(doc.read_text())) == fences, doc


@pytest.mark.parametrize(("doc", "line", "code"), _cases())
def test_docs_example_runs(doc, line, code, monkeypatch, tmp_path):
    """The block runs alone; it may write files only where it says (relative to the root)."""
    for need in _NEEDS.findall(code):
        path = Path(need) if os.path.isabs(need) else ROOT / need
        if not path.exists():
            pytest.skip(f"{doc.name}:{line} needs {need}, not present on this machine")
    monkeypatch.chdir(ROOT)
    monkeypatch.setenv("MPLBACKEND", "Agg")
    namespace = {"__name__": "__docs_example__"}
    before = _git_status()
    exec(compile(code, f"{doc}:{line}", "exec"), namespace)
    after = _git_status()
    if before is not None and after is not None:
        new = sorted(set(after.splitlines()) - set(before.splitlines()))
        assert not new, f"{doc.name}:{line} changed the checkout (write under runs/): {new}"
