"""Write the known-miss table of problems/README.md from the reference files (evopt.zoo.known_miss_table).

tests/test_zoo.py checks that the README holds what this writes: a band or a reference changed in a
reference.toml without running this fails the suite.

Run: python tools/zoo_readme.py
"""

from __future__ import annotations

from pathlib import Path

from evopt.zoo import known_miss_table

README = Path(__file__).resolve().parents[1] / "problems" / "README.md"
START = "<!-- known misses: written by tools/zoo_readme.py from the reference files -->"
END = "<!-- end of known misses -->"


def section() -> str:
    return f"{START}\n{known_miss_table()}\n{END}"


def main() -> None:
    text = README.read_text()
    head, _, rest = text.partition(START)
    _, _, tail = rest.partition(END)
    README.write_text(head + section() + tail)


if __name__ == "__main__":
    main()
