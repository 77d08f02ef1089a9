"""Closed-loop study (issue 18): policies on the frozen Kepler encoder, scored by task success in MetaWorld.

`python -m examples.closed_loop --task reach-v3 --demos 20 --train-steps 2000 --eval-episodes 50 --out DIR`

| module | job |
|---|---|
| `config` | `StudyConfig` and the per-policy `lerobot-train` recipes |
| `stages` | resumable stages: demos, backbone, encoder, encoded / state-only datasets |
| `policies` | `lerobot-train` of every policy, the `kepler_latent` step put into the act_z_v checkpoint |
| `evaluate` | `lerobot-eval` per policy; expert and random baselines on the same seeds and env |
| `stats` | Wilson intervals and paired comparisons over shared seeds |
| `report` | results.json, results.md, the success-rate plot and the rollout strip |
"""
