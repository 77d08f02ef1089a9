"""The READMEs, the docs pages and the committed results speak of the product only: no issue numbers, no word about
who made or measured what, on which machine someone was lent, and no path outside the repository."""

from __future__ import annotations

import re

import pytest

from .pages import PAGES, ROOT

FILES = [*PAGES, ROOT / "mkdocs.yml",
         *sorted(p for d in ("examples/results", "bench/results") for p in (ROOT / d).rglob("*") if p.suffix in (".md", ".json"))]
PROCESS = re.compile(r"\bissues? \d+|\(issue|\bthis session|\banother session|\bsessions\b|\bagents?\b|\bborrowed\b|\bwas lent\b"
                     r"|\blent to\b|\bmeasured by\b|\.\./shared|/work/shared|MINIMAL\.md|\bthe lead\b|\bpastes?\b", re.I)


def process_text(text: str) -> list[str]:
    """The lines of a text that speak of how the project was made."""
    return [line.strip()[:160] for line in text.splitlines() if PROCESS.search(line)]


def test_the_pattern_finds_process_text_and_passes_product_text():
    assert process_text("## Objectives (issue 13)\nfine\nmeasured by another session\nthe machine is shared by several agents")
    assert process_text("see ../shared/paper/kepler.tex") == ["see ../shared/paper/kepler.tex"]
    assert process_text("`--objective export_terms` is the default; 50 episodes per cell, seeds from 100000.") == []


@pytest.mark.parametrize("path", FILES, ids=[str(p.relative_to(ROOT)) for p in FILES])
def test_no_process_text(path):
    assert process_text(path.read_text()) == []
