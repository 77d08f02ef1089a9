"""LeRobot finds the plugin the way its CLIs do, and resolves classes and processors by its naming rules."""

from __future__ import annotations

import importlib.metadata
import subprocess
import sys

from lerobot.policies.factory import get_policy_class, make_policy_config, make_pre_post_processors
from lerobot.utils.constants import POLICY_POSTPROCESSOR_DEFAULT_NAME, POLICY_PREPROCESSOR_DEFAULT_NAME

import lerobot_policy_kepler
from lerobot_policy_kepler import KeplerConfig, KeplerPolicy

DISTRIBUTION = "lerobot_policy_kepler"


def test_distribution_name_equals_the_import_package():
    # register_third_party_plugins imports the distribution's metadata Name verbatim.
    assert importlib.metadata.distribution(DISTRIBUTION).metadata["Name"] == lerobot_policy_kepler.__name__


def test_register_third_party_plugins_discovers_the_policy_type():
    code = (
        "from lerobot.configs.policies import PreTrainedConfig\n"
        "from lerobot.utils.import_utils import register_third_party_plugins\n"
        "assert 'kepler' not in PreTrainedConfig.get_known_choices()\n"
        "register_third_party_plugins()\n"
        "assert 'kepler' in PreTrainedConfig.get_known_choices()\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-3000:]


def test_factory_resolves_config_policy_and_processors():
    assert get_policy_class("kepler") is KeplerPolicy
    config = make_policy_config("kepler", device="cpu")
    assert isinstance(config, KeplerConfig) and config.type == "kepler"
    pre, post = make_pre_post_processors(config)
    assert pre.name == POLICY_PREPROCESSOR_DEFAULT_NAME and post.name == POLICY_POSTPROCESSOR_DEFAULT_NAME
    # lerobot-train / lerobot-eval pass overrides keyed by these names; an unknown key is a KeyError.
    pre_names = {step["registry_name"] for step in pre.get_config()["steps"]}
    post_names = {step["registry_name"] for step in post.get_config()["steps"]}
    assert {"rename_observations_processor", "device_processor", "normalizer_processor"} <= pre_names
    assert {"unnormalizer_processor", "device_processor"} <= post_names
