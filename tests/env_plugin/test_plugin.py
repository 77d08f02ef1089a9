"""LeRobot finds the env plugin the way its CLIs do: by distribution name, with no `--env.discover_packages_path`,
and loading it registers the env type and both processor steps without starting a simulator."""

from __future__ import annotations

import importlib.metadata
import subprocess
import sys
from pathlib import Path

import lerobot_env_kepler
from lerobot_env_kepler import ENV_TYPE

DISTRIBUTION = "lerobot_env_kepler"


def test_distribution_name_equals_the_import_package():
    # register_third_party_plugins imports the distribution's metadata Name verbatim.
    assert importlib.metadata.distribution(DISTRIBUTION).metadata["Name"] == lerobot_env_kepler.__name__


def test_register_third_party_plugins_registers_the_env_and_its_steps_without_metaworld():
    code = (
        "import sys\n"
        "from lerobot.envs.configs import EnvConfig\n"
        "from lerobot.processor import ProcessorStepRegistry\n"
        "from lerobot.utils.import_utils import register_third_party_plugins\n"
        f"assert {ENV_TYPE!r} not in EnvConfig.get_known_choices()\n"
        "register_third_party_plugins()\n"
        f"assert {ENV_TYPE!r} in EnvConfig.get_known_choices()\n"
        "assert {'kepler_latent', 'kepler_latent_tap'} <= set(ProcessorStepRegistry.list())\n"
        "assert not {'metaworld', 'mujoco'} & set(sys.modules), 'the env module loads only when an env is made'\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]


def test_lerobot_eval_knows_the_env_type_without_a_discover_flag():
    lerobot_eval = str(Path(sys.executable).with_name("lerobot-eval"))
    done = subprocess.run([lerobot_eval, f"--env.type={ENV_TYPE}", "--help"], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-3000:]
    assert "--env.episode_log" in done.stdout and "--env.fast_render" in done.stdout  # the plugin's own options
