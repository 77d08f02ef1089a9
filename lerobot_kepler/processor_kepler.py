"""Deprecated: the `kepler_latent` processor step's module is now `lerobot_kepler.latent_step`.

`processor_kepler.py` is the name LeRobot gives a policy's pipeline factories, which the policy plugin
keeps (lerobot_policy_kepler/processor_kepler.py). Importing this old path still works for one release:
it warns, and stands for `lerobot_kepler.latent_step` itself (so the step is registered and every name,
private ones too, is the same object).
"""

import sys
import warnings

from lerobot_kepler import latent_step

# The import machinery's frames are skipped, so the warning names the importing line.
warnings.warn("lerobot_kepler.processor_kepler is deprecated: import lerobot_kepler.latent_step instead; the alias "
              "goes in the next release", DeprecationWarning, skip_file_prefixes=("<frozen importlib",))
sys.modules[__name__] = latent_step
