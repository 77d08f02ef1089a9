"""`python -m examples.closed_loop` is the `kepler-closed-loop` command (the same options, the same help),
and the README's closed-loop tables are the ones `closed_loop.readme` renders from the results.json they name."""

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

from lerobot_kepler.closed_loop.readme import readme_section

REPO = Path(__file__).resolve().parents[2]
BLOCK = re.compile(r"<!-- closed-loop-results: (?P<path>\S+) -->\n(?P<body>.*?)\n<!-- /closed-loop-results -->", re.S)


def test_the_example_runs_the_package_command():
    script = subprocess.run([sys.executable, "-m", "examples.closed_loop", "--help"], cwd=REPO, capture_output=True, text=True, timeout=120)
    tool = subprocess.run([str(Path(sys.executable).with_name("kepler-closed-loop")), "--help"], capture_output=True, text=True, timeout=120)
    assert script.returncode == tool.returncode == 0, script.stderr[-2000:] + tool.stderr[-2000:]
    assert script.stdout == tool.stdout and "--eval-episodes" in script.stdout


def test_readme_closed_loop_tables_equal_the_results_json_they_name():
    blocks = list(BLOCK.finditer((REPO / "README.md").read_text()))
    if not blocks:
        pytest.skip("README.md has no <!-- closed-loop-results: PATH --> block yet")
    for found in blocks:
        results = REPO / found["path"]
        assert results.is_file(), f"the README names {found['path']}, which is not committed"
        expected = readme_section(json.loads(results.read_text())).strip()
        assert found["body"].strip() == expected, (f"README closed-loop tables differ from {found['path']}: paste "
                                                    "its readme_section.md (kepler-closed-loop writes it) between the markers")
