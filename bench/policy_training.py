"""ACT training throughput on z_v vs. on camera frames: the closed-loop study's recipes, side by side.

The goal: ACT on z_v + state trains at 5x or more the samples/s of ACT on images +
state. Both run the study's exact `lerobot-train` command (lerobot_kepler/closed_loop/policies.train_command:
ACT dim 256, 2+1 layers, chunk 20, batch 16, one OpenMP thread) on MetaWorld expert demonstrations
recorded here (button-press-topdown-v3). Samples/s comes from lerobot-train's own timers (update + data
time per step, the first log window dropped as warm-up).
- act_z_v: the dataset as the study trains it (kepler-encode-dataset --drop-cameras, then only the
  columns ACT reads). Its cost does not depend on the frame size: the column is d floats. The encoder is
  a randomly initialised tiny one (the timing does not depend on its weights); its one-time encoding
  cost per frame is reported beside.
- act_images at each frame size: ResNet-18 from scratch on the decoded frames (PyAV), as in the study.
Runs interleave (z_v first and last) so a load change on a shared machine shows as a z_v drift.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

from converters.metaworld.record import RecordConfig, record
from lerobot_kepler.closed_loop import policies, stages
from lerobot_kepler.closed_loop.config import StudyConfig
from lerobot_kepler.model.configuration_kepler import KeplerEncoderConfig
from lerobot_kepler.model.modeling_kepler import KeplerEncoder

TASK = "button-press-topdown-v3"
SIZES = (64, 128, 224)


def _train(cfg: StudyConfig, policy: str, dataset: Path, work: Path, tag: str) -> float:
    log = work / "logs" / f"train_{tag}.log"
    stages.run_cli(policies.train_command(cfg, policy, dataset, None, work / "runs" / tag), log)
    rate = policies.samples_per_second(log, cfg.batch_size, skip_first=True)
    if rate is None:
        raise RuntimeError(f"{log}: no timed log window after the warm-up one; give more steps")
    return rate


def run(sizes=SIZES, episodes: int = 3, steps: int = 40, tiny: bool = False) -> dict:
    with tempfile.TemporaryDirectory(prefix="bench_policy_") as tmp:
        work = Path(tmp)
        cfg = StudyConfig(tasks=[TASK], demos=episodes, train_steps=steps, eval_episodes=1, out=work, size=min(sizes),
                          tiny=tiny, progress=False)
        demos = {}
        for size in sizes:
            record(RecordConfig(tasks=[TASK], episodes=episodes, seed=0, out=work / f"demos_{size}", size=size, progress=False))
            demos[size] = work / f"demos_{size}" / TASK
        encoder_dir = work / "encoder"
        KeplerEncoder(KeplerEncoderConfig.tiny(image_size=min(sizes))).save_pretrained(encoder_dir)
        z_v_root = stages.encoded_dataset(cfg, TASK, demos[min(sizes)], encoder_dir)
        encoded = stages.read_done(z_v_root.parent)

        rates = {"act_z_v": [_train(cfg, "act_z_v", z_v_root, work, "z_v_first")]}
        for size in sizes:
            rates[f"act_images_{size}px"] = _train(cfg, "act_images", demos[size], work, f"images_{size}")
        rates["act_z_v"].append(_train(cfg, "act_z_v", z_v_root, work, "z_v_last"))

    # Figures from the rates as recorded (rounded), so that every ratio in the JSON follows from its numbers.
    rates = {k: [round(x, 2) for x in v] if isinstance(v, list) else round(v, 2) for k, v in rates.items()}
    z_v = sum(rates["act_z_v"]) / 2
    figures = [{"what": f"ACT train samples/s, z_v + state vs images {size}px + state",
                "figure": f"{z_v:.1f}", "reference": f"{rates[f'act_images_{size}px']:.1f}",
                "ratio": f"{z_v / rates[f'act_images_{size}px']:.2f}x"} for size in sizes]
    return {"task": TASK, "episodes": episodes, "steps": steps, "batch_size": cfg.batch_size, "act_args": cfg.act_args(),
            "samples_per_s": rates,
            # The one-time cost z_v's rate does not include: the kepler-encode-dataset run (process start included).
            "encode_wall_s": round(encoded["seconds"], 1), "encoded_frames": encoded["rows"], "figures": figures}
