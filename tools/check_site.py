"""Check a built docs site for broken internal links: every relative href/src resolves to a file
in the site, and every #anchor to an id in its page; and for what renders wrong: a Sphinx role left
as text (``:func:`` before a name: mkdocstrings does not read roles), a cross-reference left
unresolved (``[name][evopt.x]`` as text) and a table column empty in every row (a docstring entry
whose description went into the type column). Run after ``mkdocs build -d SITE``:

    python tools/check_site.py SITE

Exit 1, with one line per defect, if any is found. External links (http, mailto) are not
fetched: the site is checked as it would be served on a closed network.
"""

from __future__ import annotations

import re
import sys
from html.parser import HTMLParser
from pathlib import Path
from urllib.parse import unquote, urlsplit


class _Page(HTMLParser):
    def __init__(self) -> None:
        super().__init__()
        self.links: list[str] = []
        self.ids: set[str] = set()

    def handle_starttag(self, tag: str, attrs: list) -> None:
        a = dict(attrs)
        if a.get("id"):
            self.ids.add(a["id"])
        if tag == "a" and a.get("name"):
            self.ids.add(a["name"])
        for key in ("href", "src"):
            if a.get(key) and not (tag == "link" and a.get("rel") in ("canonical",)):
                self.links.append(a[key])


class _Tables(HTMLParser):
    """The text of every table cell: tables[k] = (header cells, body rows of cells)."""

    def __init__(self) -> None:
        super().__init__()
        self.tables: list[tuple[list[str], list[list[str]]]] = []
        self._cell: list[str] | None = None
        self._row: list[str] | None = None
        self._in_head = False

    def handle_starttag(self, tag: str, attrs: list) -> None:
        if tag == "table":
            self.tables.append(([], []))
        elif tag == "thead":
            self._in_head = True
        elif tag == "tr" and self.tables:
            self._row = []
        elif tag in ("td", "th") and self._row is not None:
            self._cell = []

    def handle_endtag(self, tag: str) -> None:
        if tag in ("td", "th") and self._cell is not None and self._row is not None:
            self._row.append(" ".join("".join(self._cell).split()))
            self._cell = None
        elif tag == "tr" and self._row is not None and self.tables:
            head, body = self.tables[-1]
            if self._in_head:
                head.extend(self._row)
            else:
                body.append(self._row)
            self._row = None
        elif tag == "thead":
            self._in_head = False

    def handle_data(self, data: str) -> None:
        if self._cell is not None:
            self._cell.append(data)


#: a Sphinx role as mkdocs renders it (the role's text, then the name as code)
RAW_ROLE = re.compile(r":(?:func|class|meth|attr|mod|data|obj|exc|py:\w+):(?:<code>|`)")
#: an autorefs cross-reference that did not resolve, left as Markdown text
RAW_XREF = re.compile(r"\]\[evopt\.[\w.]+\]")


def render_defects(name: str, html: str) -> list[str]:
    """What renders wrong in one page's HTML (see the module docstring), as 'page: what' lines."""
    out = []
    text = re.sub(r"<(script|style)\b.*?</\1>", "", html, flags=re.S)
    roles = RAW_ROLE.findall(text)
    if roles:
        first = RAW_ROLE.search(text)
        context = re.sub(r"<[^>]+>", "", text[first.start():first.start() + 80])
        out.append(f"{name}: {len(roles)} Sphinx roles shown as text (first: {context.strip()!r})")
    xrefs = RAW_XREF.findall(re.sub(r"<(pre|code)\b.*?</\1>", "", text, flags=re.S))
    if xrefs:
        out.append(f"{name}: {len(xrefs)} unresolved cross-references shown as text (first: {xrefs[0]!r})")
    tables = _Tables()
    tables.feed(text)
    for k, (head, body) in enumerate(tables.tables):
        if not head or not body:
            continue
        if "Type" in head:
            j = head.index("Type")
            prose = [row[0] for row in body if j < len(row) and (
                row[j].endswith(".") or " the " in f" {row[j]} " or (len(row[j]) > 60 and "|" not in row[j]))]
            if prose:
                out.append(f"{name}: table {k + 1} ({', '.join(head)}): a description in the Type column of "
                           f"{len(prose)} rows (first: {prose[0]!r}; write 'name' and the description indented below)")
        for j, title in enumerate(head):
            if all(j < len(row) and not row[j] for row in body) and not all(j >= len(row) for row in body):
                out.append(f"{name}: table {k + 1} ({', '.join(head)}): column {title!r} is empty in all "
                           f"{len(body)} rows")
    return out


def _parse(path: Path) -> _Page:
    page = _Page()
    page.feed(path.read_text(encoding="utf-8", errors="replace"))
    return page


def check(site: Path) -> list[str]:
    """Broken internal links of the site at ``site``, as 'page: link (why)' lines."""
    pages = {p: _parse(p) for p in site.rglob("*.html")}
    broken = []
    for path, page in pages.items():
        for link in page.links:
            parts = urlsplit(link)
            if parts.scheme or link.startswith(("//", "data:", "mailto:", "javascript:")):
                continue
            if not parts.path:
                target = path
            elif parts.path.startswith("/"):  # site-root relative (the 404 page's links)
                target = (site / unquote(parts.path).lstrip("/")).resolve()
            else:
                target = (path.parent / unquote(parts.path)).resolve()
            if target.is_dir():
                target = target / "index.html"
            if not target.exists():
                broken.append(f"{path.relative_to(site)}: {link} (no such file)")
                continue
            if parts.fragment and target.suffix == ".html":
                ids = pages[target].ids if target in pages else _parse(target).ids
                if unquote(parts.fragment) not in ids:
                    broken.append(f"{path.relative_to(site)}: {link} (no anchor #{parts.fragment})")
    return broken


def main(argv: list[str]) -> int:
    if len(argv) != 1 or not Path(argv[0]).is_dir():
        print("usage: python tools/check_site.py SITE_DIR", file=sys.stderr)
        return 2
    site = Path(argv[0]).resolve()
    broken = check(site)
    defects = [d for p in sorted(site.rglob("*.html"))
               for d in render_defects(str(p.relative_to(site)), p.read_text(encoding="utf-8", errors="replace"))]
    for line in broken + defects:
        print(line)
    n = len(list(site.rglob("*.html")))
    print(f"{n} pages, {len(broken)} broken internal links, {len(defects)} rendering defects", file=sys.stderr)
    return 1 if broken or defects else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
