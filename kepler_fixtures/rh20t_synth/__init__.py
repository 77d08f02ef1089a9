"""Synthetic RH20T scenes in the official on-disk layout, with every known trap of the real data.

    kepler-synth-rh20t --out DIR --seed S [--configs 1 3] [--scenes-per-config N]
        [--frames N] [--traps default|none|NAME ...] [--image-size 128x96]
    (or python -m kepler_fixtures.rh20t_synth ...)

A test and demo fixture, not product code: it gives the tests, `make demo` and the benches RH20T input
without the real corpus. It stands above the converter in the layers contract (it reads the
converter's config table, `converters.rh20t.configs`); no library module imports it.

The pictures depend on the state (a projected stick-figure arm that moves with the joints, fingers
that open with the gripper, a red contact disc) and the force depends on table contact, so a probe
trained later has a real signal to find. `synth_manifest.json` at the corpus root lists every scene,
its traps and the ground truth a reader must reach.

Manifest: {"generator", "seed", "configs", "scenes_per_config", "frames_per_scene", "fixed_cameras",
"image_size", "traps", "scenes": [entry]}; each entry (per-camera values are {serial: value}):
  path (relative to the corpus root), name, cfg, robot_type, human, seed, traps (sorted names),
  cameras, in_hand, trap_camera (the fixed camera the camera traps hit, else null),
  missing_camera_part, calib (-1 = none), finish_time, rating (null = missing), fps, image_size,
  timestamps (ticks in timestamps.npy), video_frames (decodable), usable_frames (shortest stream),
  frames_within_finish, gap ([start, end] wall ms, null), gap_threshold_ms, segments,
  segment_lengths (all ticks split at gaps), table_z, table_stiffness_n_per_m, contact_fraction,
  expected ({"frames", "segments"}: usable, within finish_time, split at gaps);
  robot scenes also: has_joint, joint_vector_length, kuka_extra, force_files, force_source
  ("sensor" | "estimate" | null), nan_frames ({serial: [tcp, force, joint frame]}), nan_hf_samples,
  hf ("present" | "empty" | "absent"), hf_samples, hf_rate_hz.
"""

from lerobot_kepler._lazy import lazy_exports

# Only the names, not their modules: `kepler-synth-rh20t --help` reads the parser (cli.py) and loads no
# renderer, torch or video library.
_EXPORTS = {
    **dict.fromkeys(("MANIFEST_NAME", "corpus_specs", "generate_scene", "generate_scene_with_truth", "generate_corpus",
                     "load_manifest", "render_state"), "kepler_fixtures.rh20t_synth.corpus"),
    "SceneSpec": "kepler_fixtures.rh20t_synth.scene", "simulate": "kepler_fixtures.rh20t_synth.scene",
    "TRAPS": "kepler_fixtures.rh20t_synth.traps",
    "main": "kepler_fixtures.rh20t_synth.cli", "PROG": "kepler_fixtures.rh20t_synth.cli",
}
__all__ = sorted(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
