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


def test_rendering_defects_are_found():
    # what mkdocstrings leaves when a docstring uses Sphinx roles, an autoref that did not resolve,
    # a Returns table with nothing in its Description, and a parameter whose description went into Type
    page = ('<p>See :func:<code>schedule_day</code> and [<code>x</code>][evopt.nowhere.x].</p>'
            '<table><thead><tr><th>Type</th><th>Description</th></tr></thead>'
            '<tbody><tr><td>Vehicle</td><td> </td></tr></tbody></table>'
            '<table><thead><tr><th>Name</th><th>Type</th><th>Description</th><th>Default</th></tr></thead>'
            '<tbody><tr><td>mass_kg</td><td>vehicle test mass m [kg] (kerb mass + driver).</td><td></td>'
            '<td>required</td></tr><tr><td>sigma</td><td>float</td><td>the factor</td><td>1.05</td></tr>'
            '</tbody></table>')
    found = _load().render_defects("api/index.html", page)
    assert len(found) == 4, found
    assert "1 Sphinx roles shown as text" in found[0]
    assert "unresolved cross-references" in found[1] and "evopt.nowhere.x" in found[1]
    assert "column 'Description' is empty in all 1 rows" in found[2]
    assert "a description in the Type column of 1 rows (first: 'mass_kg'" in found[3]


def test_a_clean_page_has_no_rendering_defects():
    page = ('<p>See <a href="#evopt.schedule_day"><code>schedule_day</code></a>; a role in code is '
            'text: <code>:func:</code> is not followed by a name.</p><pre><code>[a][evopt.b]</code></pre>'
            '<table><thead><tr><th>Name</th><th>Type</th><th>Description</th><th>Default</th></tr></thead>'
            '<tbody><tr><td>horizon</td><td>str | pd.Timedelta | None</td><td>the window</td><td>3h</td></tr>'
            '</tbody></table>')
    assert _load().render_defects("api/index.html", page) == []
