"""The Python blocks of README.md and of every page under docs/ run, page by page, in order
and in one namespace per page, as a reader would paste them, so the documentation cannot
drift from the code.

A page with no ``python`` block is not listed. Each page runs from an empty folder, so a block
that writes a file cannot litter the checkout; paths in the blocks are built from the library
(``jaxpush.io.mitpush_dir()``, ...), not from the working directory.
"""

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
BLOCK = re.compile(r"^```python\n(.*?)^```", flags=re.S | re.M)


def snippets(page: Path) -> list[str]:
    return BLOCK.findall(page.read_text())


def pages() -> list[Path]:
    """README.md and the docs/ pages that hold at least one python block."""
    candidates = [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]
    return [p for p in candidates if snippets(p)]


PAGES = pages()


def test_the_readme_and_the_guide_have_python_blocks():
    names = {p.relative_to(ROOT).as_posix() for p in PAGES}
    assert "README.md" in names and "docs/getting-started.md" in names
    assert len(names) >= 5


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.relative_to(ROOT).as_posix())
def test_every_python_block_of_the_page_runs(page, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    namespace = {"__name__": page.stem}
    name = page.relative_to(ROOT).as_posix()
    for i, code in enumerate(snippets(page), 1):
        try:
            exec(compile(code, f"{name} python block {i}", "exec"), namespace)
        except Exception as error:  # name the block that broke
            pytest.fail(f"{name} python block {i} raised {type(error).__name__}: {error}\n{code}")
