"""Train the same way with two gloo processes under torchrun and with one process (the DDP tests compare them)."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path


def train_with_ddp_and_alone(data: Path, config_text: str, tmp_path: Path, *extra: str) -> list[dict]:
    """``checkpoint.json`` of ``train-denoiser DATA --split synth_train --config <config_text> *extra`` run by two
    processes (``tmp_path/ddp``) and by one (``tmp_path/one``), in that order."""
    cfg = tmp_path / "small.toml"
    cfg.write_text(config_text)
    train = ["-m", "hqov3d.cli", "train-denoiser", str(data), "--split", "synth_train", "--config", str(cfg), *extra]
    for name, launcher in (("ddp", ["-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2"]),
                           ("one", [])):
        proc = subprocess.run([sys.executable, *launcher, *train, "--out", str(tmp_path / name)],
                              capture_output=True, text=True, timeout=600)
        assert proc.returncode == 0, proc.stderr[-3000:]
    return [json.loads((tmp_path / d / "checkpoint.json").read_text()) for d in ("ddp", "one")]
