"""The README's Python snippets run, in order and in one namespace, as a reader would paste them,
so the README cannot drift from the code."""

import re
from pathlib import Path

import pytest

README = Path(__file__).resolve().parents[1] / "README.md"


def snippets() -> list[str]:
    return re.findall(r"^```python\n(.*?)^```", README.read_text(), flags=re.S | re.M)


def test_the_readme_has_python_snippets():
    assert len(snippets()) >= 3


def test_every_readme_snippet_runs(tmp_path, monkeypatch):
    """Run from an empty folder, so a snippet that writes a file cannot litter the checkout;
    paths in the snippets are built from the library, not from the working directory."""
    monkeypatch.chdir(tmp_path)
    namespace = {"__name__": "readme"}
    for i, code in enumerate(snippets(), 1):
        try:
            exec(compile(code, f"README.md python snippet {i}", "exec"), namespace)
        except Exception as error:  # name the snippet that broke
            pytest.fail(f"README python snippet {i} raised {type(error).__name__}: {error}\n{code}")
