# The documentation site: `make docs` builds it into site/ with --strict (tests/docs/test_site.py does the same
# into a temporary folder). Pages live in docs/; docs/render.py renders their numbers and is not a page.
site_name: lerobot-kepler
site_description: The Kepler multimodal robot encoder as a LeRobot plugin
docs_dir: docs
site_dir: site
exclude_docs: |
  *.py
theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
nav:
  - Home: index.md
  - Converter: converter.md
  - Encoder and hub: encoder.md
  - Training: training.md
  - Evaluation and probes: evaluation.md
  - Policies and closed loop: policies.md
  - Monitor and diagnostics: monitor.md
  - Scale: scale.md
  - Benchmarks: benchmarks.md
  - Results: results.md
  - When something goes wrong: troubleshooting.md
markdown_extensions:
  - tables
  - toc:
      permalink: true
  - admonition
  - pymdownx.highlight
  - pymdownx.superfences
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
