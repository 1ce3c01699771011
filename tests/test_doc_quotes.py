"""The figures docs/models.md and docs/stability.md quote from docs/benchmarks.md are the ones
benchmarks/quotes.py derives from that page's tables: none is typed by hand."""

import re
import shutil
from pathlib import Path

from benchmarks import quotes

DOCS = Path(__file__).resolve().parents[1] / "docs"


def test_every_quote_is_derived_from_the_benchmark_page(tmp_path):
    for name in (*quotes.PAGES, "benchmarks.md"):
        shutil.copy(DOCS / name, tmp_path / name)
    assert quotes.refresh(tmp_path) == []
    for name in quotes.PAGES:
        assert (tmp_path / name).read_text() == (DOCS / name).read_text(), name
    used = {m.group("name") for name in quotes.PAGES
            for m in quotes.QUOTE.finditer((DOCS / name).read_text())}
    assert used == set(quotes.QUOTES)


def test_a_changed_table_changes_the_quote(tmp_path):
    for name in (*quotes.PAGES, "benchmarks.md"):
        shutil.copy(DOCS / name, tmp_path / name)
    page = (tmp_path / "benchmarks.md").read_text()
    page = re.sub(r"^\| LAF \| [0-9.]+ \|", "| LAF | 999.0 |", page, count=1, flags=re.MULTILINE)
    (tmp_path / "benchmarks.md").write_text(page)
    quotes.refresh(tmp_path)
    assert "LAF (2 lobes, 3 starts) fits in 999 s" in (tmp_path / "models.md").read_text()
