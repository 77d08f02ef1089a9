"""Closed-loop study: policies on the frozen Kepler encoder, scored by task success in MetaWorld.

`kepler-closed-loop --task reach-v3 --demos 20 --train-steps 2000 --eval-episodes 50 --out DIR`

| module | job |
|---|---|
| `cli` | `kepler-closed-loop`: the options, parsed into a `StudyConfig` |
| `config` | `StudyConfig` and the per-policy `lerobot-train` recipes |
| `study` | every stage of every task in order, then the results after each task |
| `stages` | resumable stages: demos, backbone, encoder, encoded / state-only datasets |
| `policies` | `lerobot-train` of every policy, the `kepler_latent` step put into the act_z_v checkpoint |
| `evaluate` | `lerobot-eval` per policy; expert and random baselines on the same seeds and env |
| `report` | results.json, results.md, the success-rate plot and the rollout strip |

The success-rate statistics (Wilson intervals, paired comparisons over shared seeds) are
`lerobot_kepler.bootstrap`'s. The Kepler tools, `lerobot-train` and `lerobot-eval` run as their real CLIs,
in subprocesses; the MetaWorld env is LeRobot's `kepler_metaworld` plugin (the lerobot_env_kepler distribution).
"""
