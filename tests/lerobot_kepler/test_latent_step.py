"""The `kepler_latent` processor step inside real LeRobot pipelines, datasets and robot-style observations."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from lerobot.configs import FeatureType, PipelineFeatureType, PolicyFeature
from lerobot.datasets import LeRobotDataset
from lerobot.policies.act.configuration_act import ACTConfig
from lerobot.policies.factory import make_pre_post_processors
from lerobot.processor import PolicyProcessorPipeline, ProcessorStepRegistry
from lerobot.utils.feature_utils import dataset_to_policy_features

from lerobot_kepler.spec import features as kf
from lerobot_kepler.latent_step import KEPLER_LATENT, KeplerLatentProcessorStep


@pytest.fixture(scope="module")
def encoder_dir(tiny_encoder, tmp_path_factory):
    return tiny_encoder.save_pretrained(tmp_path_factory.mktemp("encoder"))


def _z_v(encoder, images):
    with torch.no_grad():
        return encoder.encode_images(images)


def _images(batch=2, seed=0):
    return torch.rand(batch, 3, 48, 64, generator=torch.Generator().manual_seed(seed))


def test_registered_under_its_name():
    assert ProcessorStepRegistry.get("kepler_latent") is KeplerLatentProcessorStep


def test_step_in_a_pipeline_adds_z_v_and_keeps_the_rest(encoder_dir, tiny_encoder):
    pipeline = PolicyProcessorPipeline(steps=[KeplerLatentProcessorStep(encoder_path=str(encoder_dir))], name="pre")
    images, state = _images(), torch.randn(2, kf.STATE_DIM)
    out = pipeline({kf.IMAGE: images, kf.STATE: state, "action": torch.zeros(2, kf.STATE_DIM)})
    z_v = out[KEPLER_LATENT]
    assert z_v.shape == (2, tiny_encoder.config.dim) and z_v.dtype == torch.float32
    torch.testing.assert_close(z_v, _z_v(tiny_encoder, images))
    assert not torch.equal(_z_v(tiny_encoder, images.flip(0))[0], _z_v(tiny_encoder, images)[0])  # depends on the frame in its row
    assert torch.equal(out[kf.IMAGE], images) and torch.equal(out[kf.STATE], state)


def test_custom_keys_unbatched_and_robot_numpy_frames(encoder_dir, tiny_encoder):
    step = KeplerLatentProcessorStep(encoder_path=str(encoder_dir), camera_key="observation.images.front", output_key="observation.z_front")
    pipeline = PolicyProcessorPipeline(steps=[step], name="pre")
    frame = torch.randint(0, 256, (3, 48, 64), dtype=torch.uint8)
    expected = _z_v(tiny_encoder, frame[None])[0]
    single = pipeline({"observation.images.front": frame})["observation.z_front"]
    assert single.shape == (tiny_encoder.config.dim,)
    torch.testing.assert_close(single, expected)
    # A robot hands over channels-last uint8 numpy frames.
    from_numpy = step.observation({"observation.images.front": frame.permute(1, 2, 0).numpy()})["observation.z_front"]
    torch.testing.assert_close(from_numpy, expected)


def test_transform_features_declares_the_latent(encoder_dir, tiny_encoder):
    step = KeplerLatentProcessorStep(encoder_path=str(encoder_dir))
    camera = PolicyFeature(type=FeatureType.VISUAL, shape=(3, 48, 64))
    out = step.transform_features({PipelineFeatureType.OBSERVATION: {kf.IMAGE: camera}, PipelineFeatureType.ACTION: {}})
    obs = out[PipelineFeatureType.OBSERVATION]
    assert obs[kf.IMAGE] == camera
    assert obs[KEPLER_LATENT] == PolicyFeature(type=FeatureType.STATE, shape=(tiny_encoder.config.dim,))


def _token_step(encoder_dir, **kwargs) -> KeplerLatentProcessorStep:
    return KeplerLatentProcessorStep(encoder_path=str(encoder_dir), tokens_key=kf.KEPLER_TOKENS, patch_grid=3, **kwargs)


def test_tokens_key_and_patch_grid_add_the_token_export(encoder_dir, tiny_encoder):
    """The same call, batch and kernels as `encode_tokens`: the same bits; z_v is still written beside them."""
    images = _images()
    out = PolicyProcessorPipeline(steps=[_token_step(encoder_dir)], name="pre")({kf.IMAGE: images})
    with torch.no_grad():
        tokens, grid = tiny_encoder.encode_tokens(images, patch_grid=3)
    cfg = tiny_encoder.config
    assert out[kf.KEPLER_TOKENS].shape == (2, cfg.num_queries, cfg.dim) and out[kf.KEPLER_TOKENS].dtype == torch.float32
    assert torch.equal(out[kf.KEPLER_TOKENS], tokens) and torch.equal(out[kf.KEPLER_PATCH_GRID], grid)
    assert out[kf.KEPLER_PATCH_GRID].shape == (2, 9, cfg.vision_dim)
    assert torch.equal(out[KEPLER_LATENT], _z_v(tiny_encoder, images))  # eq. (7): their mean, the same bits
    single = _token_step(encoder_dir).observation({kf.IMAGE: images[0]})  # unbatched in, unbatched out
    assert single[kf.KEPLER_TOKENS].shape == (cfg.num_queries, cfg.dim) and single[kf.KEPLER_PATCH_GRID].shape == (9, cfg.vision_dim)


def test_transform_features_declares_the_token_export(encoder_dir, tiny_encoder):
    step = _token_step(encoder_dir, patch_grid_key="observation.grid")
    out = step.transform_features({PipelineFeatureType.OBSERVATION: {}})[PipelineFeatureType.OBSERVATION]
    cfg = tiny_encoder.config
    assert out[kf.KEPLER_TOKENS] == PolicyFeature(type=FeatureType.STATE, shape=(cfg.num_queries, cfg.dim))
    assert out["observation.grid"] == PolicyFeature(type=FeatureType.STATE, shape=(9, cfg.vision_dim))
    # the dataset columns' shapes: a policy trained on an encoded dataset sees the same features live
    assert out[kf.KEPLER_TOKENS].shape == kf.token_features(tokens=(cfg.num_queries, cfg.dim))[kf.KEPLER_TOKENS]["shape"]
    plain = KeplerLatentProcessorStep(encoder_path=str(encoder_dir)).transform_features({PipelineFeatureType.OBSERVATION: {}})
    assert set(plain[PipelineFeatureType.OBSERVATION]) == {KEPLER_LATENT}  # nothing unasked for


def test_token_options_survive_a_pipeline_round_trip(encoder_dir, tmp_path):
    PolicyProcessorPipeline(steps=[_token_step(encoder_dir, patch_grid_key="observation.grid")], name="pre").save_pretrained(tmp_path)
    config = json.loads((tmp_path / "pre.json").read_text())["steps"][0]["config"]
    assert (config["tokens_key"], config["patch_grid"], config["patch_grid_key"]) == (kf.KEPLER_TOKENS, 3, "observation.grid")
    reloaded = PolicyProcessorPipeline.from_pretrained(tmp_path, config_filename="pre.json").steps[0]
    assert (reloaded.tokens_key, reloaded.patch_grid, reloaded.patch_grid_key) == (kf.KEPLER_TOKENS, 3, "observation.grid")


@pytest.mark.parametrize("options, message", [
    ({"patch_grid": 0}, "patch_grid=0"),
    ({"patch_grid": 2.0}, "patch_grid=2.0"),
    ({"tokens_key": KEPLER_LATENT}, "must differ"),
])
def test_bad_token_options_are_reported(encoder_dir, options, message):
    with pytest.raises(ValueError, match=message):
        KeplerLatentProcessorStep(encoder_path=str(encoder_dir), **options)


def test_a_patch_grid_finer_than_the_patches_is_reported_on_use(encoder_dir, tiny_encoder):
    rows, cols = tiny_encoder.backbone.vit.patch_embed.grid_size
    with pytest.raises(ValueError, match=f"patch_grid={rows + 1}"):
        KeplerLatentProcessorStep(encoder_path=str(encoder_dir), patch_grid=rows + 1).observation({kf.IMAGE: _images()})


def test_pipeline_saves_and_reloads_by_registry_name(encoder_dir, tmp_path):
    pipeline = PolicyProcessorPipeline(steps=[KeplerLatentProcessorStep(encoder_path=str(encoder_dir))], name="pre")
    images = _images(seed=1)
    before = pipeline({kf.IMAGE: images})[KEPLER_LATENT]
    pipeline.save_pretrained(tmp_path)
    saved = json.loads((tmp_path / "pre.json").read_text())["steps"][0]
    assert saved["registry_name"] == "kepler_latent"
    assert saved["config"]["encoder_path"] == str(encoder_dir)
    assert "state_file" not in saved  # weights are named by encoder_path, not copied
    reloaded = PolicyProcessorPipeline.from_pretrained(tmp_path, config_filename="pre.json")
    assert torch.equal(reloaded({kf.IMAGE: images})[KEPLER_LATENT], before)


def test_encoder_loads_lazily_and_a_bad_path_is_reported_on_use(tmp_path):
    missing = tmp_path / "no-encoder-here"
    step = KeplerLatentProcessorStep(encoder_path=str(missing))  # building (or deserialising) reads nothing
    with pytest.raises(FileNotFoundError, match="no-encoder-here"):
        step.observation({kf.IMAGE: _images()})


def test_bad_inputs_are_reported(encoder_dir):
    with pytest.raises(ValueError, match="encoder_path"):
        KeplerLatentProcessorStep()
    step = KeplerLatentProcessorStep(encoder_path=str(encoder_dir))
    with pytest.raises(KeyError, match="observation.images.primary"):
        step.observation({"observation.images.wrist": _images()})
    with pytest.raises(ValueError, match=r"\[B, 3, H, W\]"):
        step.observation({kf.IMAGE: torch.rand(2, 48, 64, 3)})


def test_in_a_built_in_policy_preprocessor_on_dataset_batches(encoder_dir, tiny_encoder, tmp_path):
    """Real LeRobotDataset (mp4 decoded with PyAV) -> DataLoader -> ACT's own preprocessor with the step
    inserted before its normaliser (the encoder wants raw frames; ACT's normaliser standardises them)."""
    features = kf.converted_features(48, 64)
    dataset = LeRobotDataset.create("local/kepler_latent", fps=10, features=features, root=tmp_path / "ds",
                                    robot_type="flexiv", use_videos=True, video_backend="pyav")
    rng = np.random.default_rng(0)
    for _ in range(4):
        frame = {k: rng.standard_normal(spec["shape"]).astype(np.float32) for k, spec in features.items() if spec["dtype"] == "float32"}
        frame[kf.IMAGE] = rng.integers(0, 256, features[kf.IMAGE]["shape"], dtype=np.uint8)
        frame[kf.SOURCE_TIMESTAMP_MS] = np.zeros(1, np.int64)
        dataset.add_frame({**frame, "task": "t"})
    dataset.save_episode()
    dataset.finalize()
    dataset = LeRobotDataset("local/kepler_latent", root=tmp_path / "ds", video_backend="pyav")

    policy_features = dataset_to_policy_features(dataset.meta.features)
    act = ACTConfig(device="cpu", output_features={"action": policy_features.pop("action")}, input_features=policy_features)
    preprocessor, _ = make_pre_post_processors(act, dataset_stats=dataset.meta.stats)
    names = [type(step).__name__ for step in preprocessor.steps]
    preprocessor.steps.insert(names.index("NormalizerProcessorStep"), KeplerLatentProcessorStep(encoder_path=str(encoder_dir)))

    batch = next(iter(torch.utils.data.DataLoader(dataset, batch_size=4)))
    out = preprocessor(batch)
    assert out[KEPLER_LATENT].shape == (4, tiny_encoder.config.dim)
    torch.testing.assert_close(out[KEPLER_LATENT], _z_v(tiny_encoder, batch[kf.IMAGE]))
    assert not torch.equal(out[kf.IMAGE], batch[kf.IMAGE])  # ACT's normaliser still ran after the step


def test_the_old_module_path_warns_and_is_the_new_module():
    """`lerobot_kepler.processor_kepler`, the step's module before, imports for one release with a warning."""
    import sys

    import lerobot_kepler.latent_step as latent_step

    sys.modules.pop("lerobot_kepler.processor_kepler", None)  # an earlier import would not run the module again
    with pytest.warns(DeprecationWarning, match="processor_kepler is deprecated.*latent_step") as caught:
        import lerobot_kepler.processor_kepler as old
    assert old is latent_step and old.KeplerLatentProcessorStep is ProcessorStepRegistry.get(latent_step.REGISTRY_NAME)
    assert all(w.filename == __file__ for w in caught)
