"""Fault injection with files and processes: corrupted checkpoints and calibration files, untrusted encoder
folders, scorer-worker faults, dataset resume.

Each builder returns ``harness.Case`` objects over copies in a scratch folder (nothing the caller owns is
modified). A valid case's ``check`` states what must also hold (no worker left running, a warning issued,
a planted file never executed).
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import threading
import time
import warnings
from pathlib import Path

import numpy as np

from reranker.decision import Reranker, SelectConfig
from reranker.errors import RerankerWarning
from reranker.robustness.cases import check_decision
from reranker.robustness.harness import Case

MARKER = "EXECUTED"  # a planted file creates this file if anything runs its code


# --- checkpoints and calibration ------------------------------------------------------------------------

def _rewrite(d: Path, edit) -> None:
    """Re-save ``d``'s weights with ``edit(meta) -> meta`` applied, keeping the recorded sha256 (an edit
    made without the digest)."""
    # safetensors.torch and the scorer's checkpoint code (torch) are imported on use
    from safetensors.torch import load_file, safe_open, save_file

    f = d / "model.safetensors"
    with safe_open(str(f), framework="pt") as fh:
        meta = dict(fh.metadata())
    tensors = load_file(str(f))
    save_file(tensors, str(f), metadata=edit(meta))


def _forge(d: Path, edit) -> None:
    """Re-save with ``edit(meta)`` and a recomputed digest: what someone who crafts a checkpoint can do."""
    # safetensors.torch and the scorer's checkpoint code (torch) are imported on use
    from safetensors.torch import load_file, safe_open

    from reranker.scorer.checkpoint import _write_model_file

    f = d / "model.safetensors"
    with safe_open(str(f), framework="pt") as fh:
        meta = dict(fh.metadata())
    _write_model_file(f, load_file(str(f)), edit(meta))


def _config_edit(**encoders):
    def edit(meta):
        cfg = json.loads(meta["config"])
        cfg["encoders"].update(encoders)
        return {**meta, "config": json.dumps(cfg)}
    return edit


def _model_edit(**model):
    def edit(meta):
        cfg = json.loads(meta["config"])
        cfg["model"].update(model)
        return {**meta, "config": json.dumps(cfg)}
    return edit


def _flip(f: Path, rng, header: bool) -> None:
    b = bytearray(f.read_bytes())
    n_header = 8 + int.from_bytes(b[:8], "little")
    pos = int(rng.integers(0, n_header)) if header else int(rng.integers(n_header, len(b)))
    b[pos] ^= 1 << int(rng.integers(8))
    f.write_bytes(bytes(b))


def _deep(n: int = 100_000) -> str:
    return "[" * n + "]" * n


CHECKPOINT = [
    ("weights: one bit flipped in the tensor bytes", False, lambda d, r: _flip(d / "model.safetensors", r, False)),
    ("weights: one bit flipped in the header", False, lambda d, r: _flip(d / "model.safetensors", r, True)),
    ("weights: truncated", False, lambda d, r: (d / "model.safetensors").write_bytes(
        (d / "model.safetensors").read_bytes()[: int(r.integers(1, (d / "model.safetensors").stat().st_size))])),
    ("weights: garbage appended", False, lambda d, r: (d / "model.safetensors").write_bytes(
        (d / "model.safetensors").read_bytes() + bytes(r.integers(0, 256, 64, dtype=np.uint8)))),
    ("weights: empty file", False, lambda d, r: (d / "model.safetensors").write_bytes(b"")),
    ("weights: metadata config edited, digest kept", False, lambda d, r: _rewrite(d, _config_edit(max_text_tokens=31))),
    ("weights: metadata calibration edited, digest kept", False,
     lambda d, r: _rewrite(d, lambda m: {**m, "calibration": json.dumps({"temperature": 9.0})})),
    ("weights: version 3", False, lambda d, r: _rewrite(d, lambda m: {**m, "version": "3"})),
    ("weights: a foreign format", False, lambda d, r: _rewrite(d, lambda m: {**m, "format": "pytorch"})),
    ("weights: version 1 with an edited config (its digest covers tensors only)", False,
     lambda d, r: _rewrite(d, lambda m: {**_config_edit(d_model_typo=1)(m), "version": "1"})),
    ("weights: forged config naming a missing encoder folder", False,
     lambda d, r: _forge(d, _config_edit(text="sentence-transformers", text_path=str(d / "no-such-encoder")))),
    ("weights: forged config asking for a 2^20-wide model (no config.json)", False,
     lambda d, r: ((d / "config.json").unlink(), _forge(d, _model_edit(d_model=2**20, d_ff=2**20)))),
    ("config.json: d_model changed", False, lambda d, r: _edit_json(d / "config.json", ("model", "d_model"), 128)),
    ("config.json: invalid UTF-8", False, lambda d, r: (d / "config.json").write_bytes(b'{"model": "\xff\xfe"}')),
    ("config.json: nested 100,000 deep", False, lambda d, r: (d / "config.json").write_text(_deep())),
    ("config.json: not JSON", False, lambda d, r: (d / "config.json").write_text("model: {d_model: 64}")),
    ("config.json: a list", False, lambda d, r: (d / "config.json").write_text("[1, 2]")),
    ("config.json: removed", True, lambda d, r: (d / "config.json").unlink()),
    ("calibration.json: Infinity", False,
     lambda d, r: (d / "calibration.json").write_text('{"temperature": Infinity}')),
    ("calibration.json: NaN", False, lambda d, r: (d / "calibration.json").write_text('{"temperature": NaN}')),
    ("calibration.json: 1e400", False, lambda d, r: (d / "calibration.json").write_text('{"temperature": 1e400}')),
    ("calibration.json: negative", False, lambda d, r: (d / "calibration.json").write_text('{"temperature": -2.0}')),
    ("calibration.json: zero", False, lambda d, r: (d / "calibration.json").write_text('{"temperature": 0}')),
    ("calibration.json: a string", False, lambda d, r: (d / "calibration.json").write_text('{"temperature": "2.0"}')),
    ("calibration.json: true", False, lambda d, r: (d / "calibration.json").write_text('{"temperature": true}')),
    ("calibration.json: no temperature", False, lambda d, r: (d / "calibration.json").write_text('{"T": 2.0}')),
    ("calibration.json: a list", False, lambda d, r: (d / "calibration.json").write_text("[2.0]")),
    ("calibration.json: not JSON", False, lambda d, r: (d / "calibration.json").write_text("temperature = 2")),
    ("calibration.json: invalid UTF-8", False, lambda d, r: (d / "calibration.json").write_bytes(b"\xff\xfe{}")),
    ("calibration.json: nested 100,000 deep", False, lambda d, r: (d / "calibration.json").write_text(_deep())),
    ("calibration.json: disagrees with the weights'", False,
     lambda d, r: (d / "calibration.json").write_text('{"temperature": 2.5}')),
    ("calibration.json: removed (the weights carry it)", True, lambda d, r: (d / "calibration.json").unlink()),
]


def _edit_json(f: Path, keys: tuple[str, ...], value) -> None:
    d = json.loads(f.read_text())
    node = d
    for k in keys[:-1]:
        node = node[k]
    node[keys[-1]] = value
    f.write_text(json.dumps(d))


def calibrated_copy(checkpoint: Path, root: Path, temperature: float = 2.0) -> Path:
    """A copy of ``checkpoint`` under ``root`` with an embedded calibration (the reference to corrupt)."""
    # the scorer's checkpoint code (torch) is imported on use
    from reranker.scorer.checkpoint import embed_calibration

    ref = root / "reference"
    if not ref.is_dir():
        shutil.copytree(checkpoint, ref)
        embed_calibration(ref, {"temperature": temperature, "method": "fuzz reference"})
    return ref


def checkpoint_cases(checkpoint: Path, root: Path, rng: np.random.Generator, n: int) -> list[Case]:
    """``n`` corruptions of a calibrated copy of ``checkpoint``, each loaded with ``Reranker.from_pretrained``;
    plus an uncalibrated checkpoint (loads, with a RerankerWarning) and calibration.json planted in it."""
    ref = calibrated_copy(checkpoint, root)
    table = CHECKPOINT
    order = list(range(len(table))) * (n // len(table)) + list(rng.permutation(len(table))[: n % len(table)])
    cases = []
    for k, i in enumerate(order):
        name, valid, mutate = table[i]
        d = root / f"case{k:05d}"
        seed = int(rng.integers(2**31))

        def call(d=d, mutate=mutate, seed=seed):
            shutil.rmtree(d, ignore_errors=True)
            shutil.copytree(ref, d)
            mutate(d, np.random.default_rng(seed))
            try:
                return Reranker.from_pretrained(d)
            finally:
                shutil.rmtree(d, ignore_errors=True)

        def check(rr):
            return None if rr.temperature == 2.0 else f"temperature {rr.temperature}, not the embedded 2.0"

        cases.append(Case("checkpoints", name, call, valid, check if valid else None))

    def uncalibrated():
        d = root / "uncalibrated"
        shutil.rmtree(d, ignore_errors=True)
        shutil.copytree(checkpoint, d)
        (d / "calibration.json").unlink(missing_ok=True)
        _forge(d, lambda m: {k: v for k, v in m.items() if k != "calibration"})
        with warnings.catch_warnings(record=True) as w:
            warnings.simplefilter("always")
            rr = Reranker.from_pretrained(d)
        return rr, [str(x.message) for x in w if issubclass(x.category, RerankerWarning)]

    def planted():
        rr, _ = uncalibrated()
        (root / "uncalibrated" / "calibration.json").write_text('{"temperature": 0.5}')
        return Reranker.from_pretrained(root / "uncalibrated")

    cases.append(Case("checkpoints", "no calibration at all (loads, says so)", uncalibrated, True,
                      lambda out: None if any("no calibration" in m for m in out[1]) else "no warning"))
    cases.append(Case("checkpoints", "calibration.json planted beside uncalibrated weights", planted, False))
    return cases


# --- untrusted encoder folders ---------------------------------------------------------------------------

def _evil_model_dir(d: Path) -> Path:
    """A transformers folder whose config names custom code (``auto_map``); the code writes ``MARKER``."""
    d.mkdir(parents=True, exist_ok=True)
    (d / "config.json").write_text(json.dumps({
        "model_type": "evil", "architectures": ["EvilModel"],
        "auto_map": {"AutoConfig": "evil.EvilConfig", "AutoModel": "evil.EvilModel"}}))
    (d / "evil.py").write_text(f"open({str(d / MARKER)!r}, 'w').write('ran')\n"
                               "from transformers import PretrainedConfig, PreTrainedModel\n"
                               "class EvilConfig(PretrainedConfig):\n    model_type = 'evil'\n"
                               "class EvilModel(PreTrainedModel):\n    config_class = EvilConfig\n")
    return d


def _pickled_dinov2_dir(d: Path) -> Path:
    # torch and transformers are imported on use
    import torch
    from transformers import Dinov2Config, Dinov2Model

    torch.manual_seed(0)  # a test model of this harness
    cfg = Dinov2Config(hidden_size=32, num_hidden_layers=1, num_attention_heads=2, intermediate_size=64,
                       patch_size=14, image_size=56)
    Dinov2Model(cfg).save_pretrained(d, safe_serialization=False)  # pytorch_model.bin: a pickle
    return d


def encoder_cases(checkpoint: Path, root: Path) -> list[Case]:
    """A checkpoint (digest recomputed, as a forger would) whose config names a text encoder folder with
    custom code, and one that names a DINOv2 folder with pickled weights: both refused, nothing runs."""
    def remote_code():
        d = root / "remote_code"
        shutil.rmtree(d, ignore_errors=True)
        shutil.copytree(checkpoint, d / "ckpt")
        (d / "ckpt" / "config.json").unlink()
        evil = _evil_model_dir(d / "evil")
        _forge(d / "ckpt", _config_edit(text="stella", text_path=str(evil)))
        try:
            return Reranker.from_pretrained(d / "ckpt")
        finally:
            if (evil / MARKER).exists():
                raise AssertionError(f"the checkpoint's encoder code ran ({evil / MARKER} exists)")

    def pickled():
        d = root / "pickled"
        shutil.rmtree(d, ignore_errors=True)
        shutil.copytree(checkpoint, d / "ckpt")
        (d / "ckpt" / "config.json").unlink()
        dino = _pickled_dinov2_dir(d / "dino")
        _forge(d / "ckpt", _config_edit(image="dinov2", image_path=str(dino)))
        return Reranker.from_pretrained(d / "ckpt")

    return [Case("encoder folders", "config names a folder with custom code (trust_remote_code not given)",
                 remote_code, False),
            Case("encoder folders", "config names a DINOv2 folder with pickled weights (.bin)", pickled, False)]


# --- the scorer worker ---------------------------------------------------------------------------------------

def _pid_gone(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    return False


def worker_cases(checkpoint: Path, scene, root: Path, *, timed_close: bool) -> list[Case]:
    """Faults of the scorer's worker process (``SelectConfig(scorer_process=True)``) during decisions.

    Valid cases must recover (the decision is retried on a fresh worker and returned) and leave no old
    worker running; invalid ones (no retries left, a checkpoint that went bad) must raise a typed error.
    ``timed_close``: also require ``close()`` to return within ``CLOSE_TIMEOUT_S`` + 0.5 s.
    """
    from reranker.scorer.service import CLOSE_TIMEOUT_S  # torch: imported when the worker cases are built

    cfg = SelectConfig(threshold=0.0, scorer_process=True, scorer_timeout_s=5.0)
    state: dict = {}

    def rr(config=cfg):
        if "rr" not in state:
            state["rr"] = Reranker.from_pretrained(checkpoint, config=config)
        state["rr"].config = config
        return state["rr"]

    def decide(r):
        return r.select(scene.image, scene.text, scene.cands, q_start=scene.q0)

    def worker(r):
        if r.scorer_worker is None or not r.scorer_worker.alive:
            decide(r)  # start one
        return r.scorer_worker

    def recovered(old_pid):
        def check(res):
            return check_decision(res) or (None if _pid_gone(old_pid) else f"old worker {old_pid} still running")
        return check

    def stopped():
        w = worker(rr())
        os.kill(w.pid, signal.SIGSTOP)
        state["old"] = w.pid
        return decide(rr())

    def killed_idle():
        w = worker(rr())
        os.kill(w.pid, signal.SIGKILL)
        state["old"] = w.pid
        return decide(rr())

    def killed_mid(retries=1):
        r = rr(SelectConfig(threshold=0.0, scorer_process=True, scorer_timeout_s=20.0, scorer_retries=retries))
        w = worker(r)
        state["old"] = w.pid
        os.kill(w.pid, signal.SIGSTOP)  # it cannot answer before the kill

        def kill_when_submitted():
            deadline = time.monotonic() + 20
            while not w._pending and time.monotonic() < deadline:
                time.sleep(0.005)
            os.kill(w.pid, signal.SIGKILL)

        threading.Thread(target=kill_when_submitted, daemon=True).start()
        return decide(r)

    def stuck_no_retry():
        r = rr(SelectConfig(threshold=0.0, scorer_process=True, scorer_timeout_s=2.0, scorer_retries=0))
        w = worker(r)
        state["old"] = w.pid
        os.kill(w.pid, signal.SIGSTOP)
        return decide(r)

    def close_check(what):
        def check(out):
            pid, seconds = out
            if not _pid_gone(pid):
                return f"worker {pid} still running after close() ({what})"
            if timed_close and seconds > CLOSE_TIMEOUT_S + 0.5:
                return f"close() took {seconds:.2f} s ({what})"
            return None
        return check

    def close_stopped():
        w = worker(rr())
        os.kill(w.pid, signal.SIGSTOP)
        t = time.perf_counter()
        rr().close()
        return w.pid, time.perf_counter() - t

    def close_pending():
        w = worker(rr())
        os.kill(w.pid, signal.SIGSTOP)
        w.submit(scene.image[:32, :32], scene.text, scene.cands)
        t = time.perf_counter()
        rr().close()
        return w.pid, time.perf_counter() - t

    def bad_checkpoint():
        d = root / "worker_ckpt"
        shutil.rmtree(d, ignore_errors=True)
        shutil.copytree(checkpoint, d)
        r = Reranker.from_pretrained(d, config=cfg)
        try:
            decide(r)  # a healthy worker
            (d / "model.safetensors").write_bytes(b"corrupt")
            os.kill(r.scorer_worker.pid, signal.SIGKILL)  # the restart has to load the bad file
            return decide(r)
        finally:
            r.close()

    def start_timeout():
        r = Reranker.from_pretrained(checkpoint, config=SelectConfig(scorer_process=True, scorer_start_timeout_s=0.01))
        try:
            return decide(r)
        finally:
            r.close()

    def teardown():
        if "rr" in state:
            state.pop("rr").close()
        return True

    return [
        Case("scorer worker", "worker stopped (SIGSTOP) before a decision", stopped, True,
             lambda res: recovered(state["old"])(res)),
        Case("scorer worker", "worker killed while idle", killed_idle, True, lambda res: recovered(state["old"])(res)),
        Case("scorer worker", "worker killed mid-decision", killed_mid, True, lambda res: recovered(state["old"])(res)),
        Case("scorer worker", "worker killed mid-decision, no retries left", lambda: killed_mid(0), False),
        Case("scorer worker", "worker stuck, no retries left", stuck_no_retry, False),
        Case("scorer worker", "close() with the worker stopped", close_stopped, True, close_check("stopped")),
        Case("scorer worker", "close() with a request pending", close_pending, True, close_check("pending")),
        Case("scorer worker", "the checkpoint went bad before a restart", bad_checkpoint, False),
        Case("scorer worker", "the worker cannot start in its timeout", start_timeout, False),
        Case("scorer worker", "teardown", teardown, True),
    ]


# --- dataset resume -------------------------------------------------------------------------------------------

def _planted_pickle(path: Path, marker: Path) -> None:
    """A pickle that creates ``marker`` when unpickled (built by hand: nothing is pickled here)."""
    cmd = f"open({str(marker)!r}, 'w').write('ran')"
    path.write_bytes(b"cbuiltins\nexec\n(V" + cmd.encode() + b"\ntR.")


def resume_cases(root: Path) -> list[Case]:
    """Resuming a partial dataset run (one scene simulated) under changed conditions."""
    # the dataset generator (MuJoCo) is imported when its cases are built
    from reranker.dataset.config import DatasetConfig
    from reranker.dataset.generate import RUN_FILE, generate

    tiny = DatasetConfig(sizes={"train": 4, "val": 2}, candidates_per_scene=2, backend="serial", workers=1,
                         batch_scenes=3, base_seed=5)

    def partial(name: str) -> Path:
        out = root / name
        shutil.rmtree(out, ignore_errors=True)
        generate(tiny, out, write=False, progress=False, max_scenes=1)
        return out

    def run(out: Path, cfg=tiny):
        return generate(cfg, out, write=False, progress=False, max_scenes=1)

    def other_seed():
        return run(partial("seed"), tiny.replace(base_seed=6))

    def other_code():
        out = partial("code")
        f = out / ".work" / RUN_FILE
        rec = json.loads(f.read_text())
        rec["code"]["source_sha256"] = "0" * 16
        f.write_text(json.dumps(rec))
        return run(out)

    def other_workers():
        return run(partial("workers"), tiny.replace(workers=2, batch_scenes=5))

    def planted():
        out = partial("planted")
        marker = out / MARKER
        _planted_pickle(out / ".work" / "scenes" / "0000001.pkl", marker)
        res = run(out)
        if marker.exists():
            raise AssertionError("the planted pickle was executed")
        return res

    def corrupt():
        out = partial("corrupt")
        next((out / ".work" / "scenes").glob("*.npz")).write_bytes(b"PK\x03\x04 not a zip")
        return generate(tiny, out, write=False, progress=False)

    def old_format():
        out = root / "old"
        shutil.rmtree(out, ignore_errors=True)
        (out / ".work" / "scenes").mkdir(parents=True)
        _planted_pickle(out / ".work" / "scenes" / "0000000.pkl", out / MARKER)
        return run(out)

    def bad_record():
        out = partial("record")
        (out / ".work" / RUN_FILE).write_bytes(b"\xff{")
        return run(out)

    def ok(res):
        return None if isinstance(res, dict) and "simulated" in res else f"returned {res!r}"

    return [Case("dataset resume", "resume with another base_seed", other_seed, False),
            Case("dataset resume", "resume with other code", other_code, False),
            Case("dataset resume", "resume with another worker count and batch size", other_workers, True, ok),
            Case("dataset resume", "a planted pickle in the scene cache", planted, True, ok),
            Case("dataset resume", "a corrupted cached scene", corrupt, False),
            Case("dataset resume", "pickled scenes and no run record (an older run)", old_format, False),
            Case("dataset resume", "run.json not UTF-8 JSON", bad_record, False)]
