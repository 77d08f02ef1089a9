"""The documentation the docs tests read: README.md, the READMEs of the repository's packages and the docs pages."""

from __future__ import annotations

from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
# Folders of the repository whose READMEs are documentation (not demo_out/'s model cards, not caches).
PACKAGE_DIRS = ("converters", "policies_stub", "env_plugin", "lerobot_kepler", "kepler_fixtures", "bench", "examples")
READMES = [ROOT / "README.md", *sorted(p for d in PACKAGE_DIRS for p in (ROOT / d).rglob("README.md"))]
DOCS = sorted((ROOT / "docs").rglob("*.md"))
PAGES = READMES + DOCS
