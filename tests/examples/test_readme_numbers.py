"""The README's demo tables are the ones `make demo` renders from the results.json the README names.

The README holds them between `<!-- demo-results: PATH -->` and `<!-- /demo-results -->`, PATH being a
committed copy of one `make demo` run's demo_out/report/results.json; the block must equal
`examples/demo_report.readme_section` of that file (the demo also writes the block itself to
demo_out/report/readme_section.md), so a table typed by hand, or left from an older run, fails here.
"""

import json
import re
from pathlib import Path

import pytest

from .scripts import load_example

readme_section = load_example("demo_report").readme_section

REPO = Path(__file__).resolve().parents[2]
RESULTS = "examples/results/demo_results.json"
BLOCK = re.compile(r"<!-- demo-results: (?P<path>\S+) -->\n(?P<body>.*?)\n<!-- /demo-results -->", re.S)


def readme_block(text: str) -> tuple[str, str] | None:
    """(the results path the README names, the block's text) or None without a block."""
    found = BLOCK.search(text)
    return (found["path"], found["body"].strip()) if found else None


def test_the_readme_block_parser_reads_the_named_path_and_body():
    text = "intro\n<!-- demo-results: examples/results/x.json -->\n| a |\n|---|\n| 1 |\n<!-- /demo-results -->\nrest"
    assert readme_block(text) == ("examples/results/x.json", "| a |\n|---|\n| 1 |")
    assert readme_block("no block here") is None


def test_readme_demo_tables_equal_the_results_json_they_name():
    results = REPO / RESULTS
    if not results.is_file():
        pytest.skip(f"{RESULTS} is not committed: copy demo_out/report/results.json of a fresh `make demo` run there")
    block = readme_block((REPO / "README.md").read_text())
    assert block is not None, ("README.md has no <!-- demo-results: ... --> block: paste demo_out/report/readme_section.md "
                               f"between <!-- demo-results: {RESULTS} --> and <!-- /demo-results -->")
    path, body = block
    assert path == RESULTS, f"the README names {path}, the committed results are {RESULTS}"
    expected = readme_section(json.loads(results.read_text())).strip()
    assert body == expected, "README demo tables differ from " + RESULTS + ": regenerate them with readme_section"
