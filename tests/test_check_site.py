"""The docs site's link checker (tools/check_site.py, run by CI on the built site) finds what it must."""

import importlib.util
from pathlib import Path

TOOL = Path(__file__).resolve().parents[1] / "tools" / "check_site.py"


def _load():
    spec = importlib.util.spec_from_file_location("check_site", TOOL)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_broken_files_and_anchors_are_found(tmp_path):
    (tmp_path / "a").mkdir()
    (tmp_path / "index.html").write_text(
        '<a href="a/">ok dir</a><a href="a/#sec">ok anchor</a><a href="a/#nope">bad anchor</a>'
        '<a href="missing/">bad file</a><a href="https://example.org/x">external</a>'
        '<img src="data:image/png;base64,AAAA"/><a href="#top">self</a><h1 id="top">t</h1>'
        '<a href="/a/index.html">root relative</a><a href="/gone.css">bad root</a>')
    (tmp_path / "a" / "index.html").write_text('<h2 id="sec">s</h2><a href="../index.html#top">back</a>')
    broken = _load().check(tmp_path)
    assert sorted(broken) == sorted(["index.html: a/#nope (no anchor #nope)", "index.html: missing/ (no such file)",
                                     "index.html: /gone.css (no such file)"])
