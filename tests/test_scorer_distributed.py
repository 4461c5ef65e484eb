"""Distributed training through accelerate: two CPU processes (gloo) run the unchanged training command."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys

import pytest

from .test_scorer_helpers import ROOT, TINY


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.slow
def test_two_cpu_processes_train(tmp_path) -> None:
    out = tmp_path / "run"
    cmd = [
        sys.executable, "-m", "accelerate.commands.launch", "--cpu", "--num_processes", "2", "--num_machines", "1",
        "--mixed_precision", "no", "--dynamo_backend", "no", "--main_process_port", str(_free_port()),
        "-m", "reranker.cli", "scorer-train", "--config", str(TINY), "--out", str(out), "--quiet",
        "--set", "train.epochs=1", "--set", "train.batch_size=16", "--set",
        "data.options.sizes={train: 64, val: 20, test: 8}",
    ]
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "OMP_NUM_THREADS": "1", "PYTHONPATH": str(ROOT)}
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300, env=env, cwd=ROOT)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    history = json.loads((out / "history.json").read_text())
    assert history[0]["step"] == 4  # 64 samples / global batch 16, each process taking 8 per step
    assert (out / "best" / "model.safetensors").is_file()
