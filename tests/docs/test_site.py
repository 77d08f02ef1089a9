"""The docs site builds with `mkdocs build --strict` (a broken link or anchor fails), and the pages' Python runs.

`pycon` snippets (`>>>` lines) of the READMEs and the docs pages run as doctests on the tiny encoder, in a
temporary folder; every `python` block compiles, and each name it imports exists, so a renamed module or
function cannot stay in the docs.
"""

from __future__ import annotations

import ast
import doctest
import importlib
import importlib.util
import re
import subprocess
import sys

import pytest

from .pages import PAGES, ROOT

PYTHON = re.compile(r"^```python\n(.*?)^```", re.M | re.S)
WITH_DOCTESTS = [p for p in PAGES if ">>> " in p.read_text()]
WITH_PYTHON = [p for p in PAGES if PYTHON.search(p.read_text())]


def _ids(pages):
    return [str(p.relative_to(ROOT)) for p in pages]


@pytest.mark.timeout(300)
def test_the_site_builds_strictly(tmp_path):
    if importlib.util.find_spec("mkdocs") is None or importlib.util.find_spec("material") is None:
        pytest.skip("mkdocs-material is not installed (pip install -e '.[docs]')")
    proc = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(tmp_path / "site")],
                          cwd=ROOT, capture_output=True, text=True, timeout=240, env={"NO_MKDOCS_2_WARNING": "1", "PATH": "/usr/bin:/bin"})
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert (tmp_path / "site" / "results" / "index.html").is_file()


def test_the_quickstarts_are_doctests():
    assert {"README.md", "docs/encoder.md"} <= set(_ids(WITH_DOCTESTS))


@pytest.mark.parametrize("page", WITH_DOCTESTS, ids=_ids(WITH_DOCTESTS))
def test_the_pages_doctests_pass(page, tmp_path, monkeypatch):
    test = doctest.DocTestParser().get_doctest(page.read_text(), {}, str(page.relative_to(ROOT)), str(page), 0)
    monkeypatch.chdir(tmp_path)  # snippets that save write here
    runner = doctest.DocTestRunner(optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    runner.run(test)
    assert runner.summarize(verbose=False).failed == 0


def imported_names(source: str) -> list[tuple[str, str | None]]:
    """(module, name or None) of every import statement of a snippet."""
    found = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            found += [(alias.name, None) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            found += [(node.module, alias.name) for alias in node.names]
    return found


def test_imported_names_lists_modules_and_names():
    assert imported_names("import torch\nfrom a.b import c, d\nx = 1\n") == [("torch", None), ("a.b", "c"), ("a.b", "d")]


@pytest.mark.parametrize("page", WITH_PYTHON, ids=_ids(WITH_PYTHON))
def test_the_pages_python_blocks_compile_and_import_what_exists(page):
    for source in PYTHON.findall(page.read_text()):
        compile(source, str(page), "exec")
        for module, name in imported_names(source):
            imported = importlib.import_module(module)
            assert name is None or hasattr(imported, name) or importlib.util.find_spec(f"{module}.{name}"), f"{page}: {module}.{name}"


def slug(heading: str) -> str:
    """The anchor GitHub and mkdocs' toc give a heading: lower case, punctuation dropped, spaces to hyphens."""
    return re.sub(r"\s+", "-", re.sub(r"[^\w\s-]", "", heading.strip().lower()))


def test_slug_is_the_anchor_of_a_heading():
    assert slug("Pretrain a backbone on your own frames (LeJEPA)") == "pretrain-a-backbone-on-your-own-frames-lejepa"
    assert slug("The `kepler` plugin policy") == "the-kepler-plugin-policy"


def test_the_readmes_links_into_the_docs_reach_a_page_and_heading():
    """mkdocs checks the links between pages; README.md is not a page, so its links into docs/ are checked here."""
    for target, anchor in re.findall(r"\]\((docs/[^)#\s]+)(?:#([^)\s]+))?\)", (ROOT / "README.md").read_text()):
        page = ROOT / target
        assert page.is_file(), target
        if anchor:
            headings = {slug(h) for h in re.findall(r"^#+ (.+)$", page.read_text(), re.M)}
            assert anchor in headings, f"{target}#{anchor}"
