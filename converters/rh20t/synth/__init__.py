"""Deprecated alias of `kepler_fixtures.rh20t_synth`, the synthetic RH20T generator (a fixture, not a
converter); it goes in the next release. Names exported here are the fixture package's."""

import warnings

from kepler_fixtures.rh20t_synth import *  # noqa: F403
from kepler_fixtures.rh20t_synth import __all__  # noqa: F401

DEPRECATION = ("converters.rh20t.synth is deprecated: the synthetic RH20T generator is now kepler_fixtures.rh20t_synth "
               "(command: kepler-synth-rh20t); the alias goes in the next release")

warnings.warn(DEPRECATION, DeprecationWarning, stacklevel=2,
              skip_file_prefixes=("<frozen importlib",))  # blame the importer, not the import machinery
