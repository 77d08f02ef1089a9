"""`converters.rh20t.synth`, the synthetic generator's old place, is a deprecated alias of kepler_fixtures.rh20t_synth:
the import and `python -m` still work and warn."""

from __future__ import annotations

import subprocess
import sys

OLD, NEW = "converters.rh20t.synth", "kepler_fixtures.rh20t_synth"


def test_the_old_import_is_the_fixture_package_and_warns():
    code = (
        "import warnings\n"
        "with warnings.catch_warnings(record=True) as caught:\n"
        "    warnings.simplefilter('always')\n"
        f"    import {OLD} as old\n"
        f"import {NEW} as new\n"
        "assert all(getattr(old, name) is getattr(new, name) for name in new.__all__)\n"
        f"ours = [w for w in caught if w.category is DeprecationWarning and '{NEW}' in str(w.message)]\n"
        "assert len(ours) == 1, [str(w.message) for w in caught]\n"
        "assert ours[0].filename == '<string>', ours[0].filename  # blamed on the importing line\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-3000:]


def test_the_old_python_m_command_runs_and_says_it_is_deprecated():
    done = subprocess.run([sys.executable, "-m", OLD, "--help"], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-3000:]
    assert "--out" in done.stdout
    assert "DeprecationWarning" in done.stderr and "kepler-synth-rh20t" in done.stderr  # shown under Python's default filter
