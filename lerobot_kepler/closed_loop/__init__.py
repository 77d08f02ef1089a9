"""Closed-loop study: policies on the frozen Kepler encoder, scored by task success in MetaWorld.

`kepler-closed-loop --task reach-v3 --demos 20 --train-steps 2000 --eval-episodes 50 --out DIR`

| module | job |
|---|---|
| `cli` | `kepler-closed-loop`: the options, parsed into a `StudyConfig`; `--search`, `--expert-check` |
| `config` | `StudyConfig`, the env seed ranges (demo, validation, evaluation), the network sizes |
| `rows` | the rows: policy, dataset and inputs of each |
| `recipes` | one learning-rate / steps recipe per policy type (recipes.json), and a training run's settings |
| `search` | the recipe search on validation seeds: search.json, recipes.json |
| `budget` | the equal wall-clock budget: the steps a measured training rate buys |
| `study` | every stage of every task in order (each seed, budget and demonstration count), then the results |
| `stages` | resumable stages: demos, backbone, encoder, z_v / token / state-only datasets |
| `policies` | `lerobot-train` of every row, the `kepler_latent` step put into the act_z_v checkpoint |
| `evaluate` | `lerobot-eval` per policy; expert and random baselines on the same seeds and env; the expert check |
| `seed_bootstrap` | success over training seeds and episodes: the two-level bootstrap, paired differences |
| `probe` | the held-out R^2 of a scene target read linearly from a feature: cross-validated ridge, cluster bootstrap |
| `probe_stage` | the probe stage: object and goal position from z_v, tokens, raw pixels, act_images' ResNet, per task |
| `report` | results.json, results.md, the success-rate plot and the rollout strip |
| `readme` | the README's tables from results.json (readme_section.md) |

The success-rate statistics with one training seed (Wilson intervals, paired comparisons over shared
seeds) are `lerobot_kepler.bootstrap`'s. The Kepler tools, `lerobot-train` and `lerobot-eval` run as their
real CLIs, in subprocesses; the MetaWorld env is LeRobot's `kepler_metaworld` plugin (the
lerobot_env_kepler distribution).
"""
