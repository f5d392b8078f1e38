"""Execute the tutorials: every ```python block of a docs page runs, in order, in one namespace."""

import re
from pathlib import Path

import pytest

DOCS = Path(__file__).resolve().parents[1] / "docs"
BLOCK = re.compile(r"^```python(?: [^\n]*)?\n(.*?)^```", re.S | re.M)
PAGES = sorted(p for p in [*DOCS.glob("*.md"), DOCS.parent / "README.md"] if BLOCK.search(p.read_text()))


def test_there_are_tutorials():
    assert PAGES, "no executable docs pages found"


@pytest.mark.parametrize("page", PAGES, ids=[p.name for p in PAGES])
def test_tutorial_runs(page, tmp_path, monkeypatch):
    import matplotlib

    matplotlib.use("Agg")
    monkeypatch.chdir(tmp_path)
    monkeypatch.syspath_prepend(str(DOCS.parent / "tools"))  # the pages' figure helper
    if not __import__("os").environ.get("EVOPT_PROBLEMS"):
        monkeypatch.setenv("EVOPT_PROBLEMS", str(DOCS.parent / "problems"))  # the zoo page's zoo
    monkeypatch.setenv("EVOPT_DOCS_DIR", str(DOCS))  # the benchmarks' recorded figures
    namespace: dict = {"__name__": f"docs.{page.stem}"}
    for i, code in enumerate(BLOCK.findall(page.read_text())):
        exec(compile(code, f"{page.name}[block {i}]", "exec"), namespace)
