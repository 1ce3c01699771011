"""The figures docs/models.md and docs/stability.md quote from docs/benchmarks.md, and the
page's own table of the speed goals, are the ones benchmarks/quotes.py derives from that
page's tables: none is typed by hand."""

import re
import shutil
from pathlib import Path

from benchmarks import quotes

DOCS = Path(__file__).resolve().parents[1] / "docs"
PAGES = (*quotes.PAGES, "benchmarks.md")


def test_every_quote_is_derived_from_the_benchmark_page(tmp_path):
    for name in PAGES:
        shutil.copy(DOCS / name, tmp_path / name)
    assert quotes.refresh(tmp_path) == []
    for name in PAGES:
        assert (tmp_path / name).read_text() == (DOCS / name).read_text(), name
    used = {m.group("name") for name in PAGES
            for m in quotes.QUOTE.finditer((DOCS / name).read_text())}
    assert used == set(quotes.QUOTES)


def test_a_changed_table_changes_the_quote(tmp_path):
    for name in PAGES:
        shutil.copy(DOCS / name, tmp_path / name)
    page = (tmp_path / "benchmarks.md").read_text()
    page = re.sub(r"^\| LAF \| [0-9.]+ \|", "| LAF | 999.0 |", page, count=1, flags=re.MULTILINE)
    (tmp_path / "benchmarks.md").write_text(page)
    quotes.refresh(tmp_path)
    assert "LAF (2 lobes, 3 starts) fits in 999 s" in (tmp_path / "models.md").read_text()
    assert ("| LAF fit, under 120 s | 999.0 s at 256² | 8.32x too slow |"
            in (tmp_path / "benchmarks.md").read_text())
