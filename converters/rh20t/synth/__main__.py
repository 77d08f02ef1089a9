"""`python -m converters.rh20t.synth`: deprecated spelling of `kepler-synth-rh20t` (kepler_fixtures.rh20t_synth)."""

import warnings

from converters.rh20t.synth import DEPRECATION, main

if __name__ == "__main__":
    # runpy imported the package, so its import-time warning blamed runpy and Python's default filter hid it.
    warnings.warn(DEPRECATION, DeprecationWarning, stacklevel=1)
    raise SystemExit(main())
