"""mkdocs hooks: the executed tutorials run in a scratch folder, so that a build writes nothing into
the repository (the pages write example scenarios and figures to their working directory)."""

from __future__ import annotations

import os
import sys
import tempfile
from pathlib import Path

_saved: list[str] = []


def on_pre_build(config, **kwargs) -> None:
    import pandas as pd

    # tables printed by the tutorials are shown whole, as a reader would print them
    pd.set_option("display.width", 200)
    pd.set_option("display.max_columns", 30)
    # the pages' figure helper (tools/docs_figures.py)
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    # the zoo page lists the repository's zoo, whether evopt is installed editable or not
    os.environ.setdefault("EVOPT_PROBLEMS", str(Path(__file__).resolve().parents[1] / "problems"))
    # the benchmarks' recorded figures (docs/_measured, written by benchmarks/*.py --record)
    os.environ.setdefault("EVOPT_DOCS_DIR", str(Path(__file__).resolve().parents[1] / "docs"))
    _saved.append(os.getcwd())
    os.chdir(tempfile.mkdtemp(prefix="evopt-docs-"))


def on_post_build(config, **kwargs) -> None:
    if _saved:
        os.chdir(_saved.pop())
