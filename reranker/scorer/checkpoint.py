"""Checkpoints of the scorer: safetensors weights with their config, validated on load; no pickle.

A checkpoint is a directory:

- ``model.safetensors``: the weights; metadata ``format``, ``version``, ``config`` (the full
  ``ScorerConfig`` as JSON), ``feature_spec`` (encoder widths, token counts and names) and ``sha256``
  (a digest of every tensor's name, dtype, shape and bytes);
- ``config.json``: the same config, for people (it must agree with the metadata);
- ``train_state.safetensors`` (optional): the optimiser's tensors, the RNG state, and in its metadata the
  epoch, step, best validation accuracy and history: what ``train --resume`` needs.

``load_model`` refuses, with a ``CheckpointError`` that says what is wrong: a missing or unreadable file,
a foreign format, a digest mismatch (corruption), a ``config.json`` that disagrees with the weights, a
config that fails validation, encoders whose features differ from those the model was trained on, and
weights whose names or shapes do not fit the model the config builds.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from pathlib import Path
from typing import Any

import torch
from safetensors import SafetensorError
from safetensors.torch import load_file, safe_open, save_file

from reranker.errors import CheckpointError, RerankerError
from reranker.scorer.config import ScorerConfig, from_dict, to_dict

FORMAT = "pmap-scorer"
VERSION = "1"
MODEL_FILE, CONFIG_FILE, STATE_FILE = "model.safetensors", "config.json", "train_state.safetensors"


def tensor_digest(tensors: dict[str, torch.Tensor]) -> str:
    h = hashlib.sha256()
    for name in sorted(tensors):
        t = tensors[name].detach().cpu().contiguous()
        h.update(f"{name}\0{t.dtype}\0{tuple(t.shape)}\0".encode())
        h.update(t.view(torch.uint8).numpy().tobytes() if t.numel() else b"")
    return h.hexdigest()


def save_checkpoint(directory: str | Path, model: torch.nn.Module, cfg: ScorerConfig, *,
                    optimizer: torch.optim.Optimizer | None = None, train_state: dict[str, Any] | None = None) -> Path:
    """Write ``directory`` (created if needed); returns it."""
    out = Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    tensors = {k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()}
    meta = {
        "format": FORMAT, "version": VERSION, "config": json.dumps(to_dict(cfg)),
        "feature_spec": json.dumps(dataclasses.asdict(model.spec)), "sha256": tensor_digest(tensors),
    }
    save_file(tensors, str(out / MODEL_FILE), metadata=meta)
    (out / CONFIG_FILE).write_text(json.dumps(to_dict(cfg), indent=2) + "\n")
    if optimizer is not None:
        _save_train_state(out / STATE_FILE, optimizer, train_state or {})
    return out


def _read_model_file(path: Path) -> tuple[dict[str, str], dict[str, torch.Tensor]]:
    f = path / MODEL_FILE if path.is_dir() else path
    if not f.is_file():
        raise CheckpointError(f"no checkpoint at {path}: expected a directory holding {MODEL_FILE}")
    try:
        with safe_open(str(f), framework="pt") as fh:
            meta = fh.metadata() or {}
        tensors = load_file(str(f))
    except (SafetensorError, OSError, ValueError) as e:
        raise CheckpointError(f"{f} is not a readable safetensors file (corrupt or truncated?): {e}") from e
    if meta.get("format") != FORMAT:
        raise CheckpointError(f"{f} is not a {FORMAT} checkpoint (metadata format={meta.get('format')!r})")
    if meta.get("version") != VERSION:
        raise CheckpointError(f"{f} has checkpoint version {meta.get('version')!r}; this code reads {VERSION!r}")
    digest = tensor_digest(tensors)
    if digest != meta.get("sha256"):
        raise CheckpointError(f"{f} is corrupt: tensor digest {digest[:12]} != recorded {str(meta.get('sha256'))[:12]}")
    return meta, tensors


def read_config(path: str | Path) -> ScorerConfig:
    """The validated config stored with a checkpoint."""
    meta, _ = _read_model_file(Path(path))
    return _parse_config(Path(path), meta)


def _parse_config(path: Path, meta: dict[str, str]) -> ScorerConfig:
    try:
        stored = json.loads(meta["config"])
        cfg = from_dict(ScorerConfig, stored)
    except (KeyError, json.JSONDecodeError, RerankerError, TypeError) as e:
        raise CheckpointError(f"checkpoint {path} holds an invalid config: {e}") from e
    side = path / CONFIG_FILE if path.is_dir() else path.with_name(CONFIG_FILE)
    if side.is_file():
        try:
            other = from_dict(ScorerConfig, json.loads(side.read_text()))
        except (json.JSONDecodeError, RerankerError, TypeError) as e:
            raise CheckpointError(f"{side} is not a valid config: {e}") from e
        if other.architecture_dict() != cfg.architecture_dict():
            diff = _diff(other.architecture_dict(), cfg.architecture_dict())
            raise CheckpointError(f"{side} does not match the weights' config at {diff}; refusing to load")
    return cfg


def _diff(a: Any, b: Any, prefix: str = "") -> list[str]:
    if isinstance(a, dict) and isinstance(b, dict):
        return [d for k in sorted(set(a) | set(b)) for d in _diff(a.get(k), b.get(k), f"{prefix}.{k}".lstrip("."))]
    return [] if a == b else [f"{prefix}: {a!r} vs {b!r}"]


def load_model(path: str | Path, *, expected: ScorerConfig | None = None, strict_encoders: bool = True):
    """-> (cfg, build(spec) -> PMAPModel with the weights loaded).

    ``expected``: refuse a checkpoint whose architecture differs from this config. ``build`` checks that
    the live encoders' ``FeatureSpec`` equals the stored one (names carry weight fingerprints; pass
    ``strict_encoders=False`` to accept other encoder weights of the same widths).
    """
    from reranker.scorer.model import FeatureSpec, PMAPModel

    path = Path(path)
    meta, tensors = _read_model_file(path)
    cfg = _parse_config(path, meta)
    if expected is not None and expected.architecture_dict() != cfg.architecture_dict():
        raise CheckpointError(f"checkpoint {path} was built with another config: "
                              f"{_diff(expected.architecture_dict(), cfg.architecture_dict())}")
    try:
        stored_spec = FeatureSpec(**json.loads(meta["feature_spec"]))
    except (KeyError, TypeError, json.JSONDecodeError) as e:
        raise CheckpointError(f"checkpoint {path} has no valid feature_spec: {e}") from e

    def build(spec: FeatureSpec) -> PMAPModel:
        fields = ("text_dim", "image_dim", "n_image_tokens") + (("text_encoder", "image_encoder") if strict_encoders else ())
        bad = [f"{f}: checkpoint {getattr(stored_spec, f)!r} vs now {getattr(spec, f)!r}"
               for f in fields if getattr(stored_spec, f) != getattr(spec, f)]
        if bad:
            raise CheckpointError(f"checkpoint {path} was trained on other encoder features: {bad}")
        model = PMAPModel(cfg, stored_spec)
        want = model.state_dict()
        missing, unexpected = sorted(set(want) - set(tensors)), sorted(set(tensors) - set(want))
        shapes = [f"{k}: {tuple(tensors[k].shape)} vs {tuple(want[k].shape)}" for k in set(want) & set(tensors)
                  if tensors[k].shape != want[k].shape]
        if missing or unexpected or shapes:
            raise CheckpointError(f"checkpoint {path} does not fit its config: missing {missing[:5]}, "
                                  f"unexpected {unexpected[:5]}, shape mismatches {shapes[:5]}")
        model.load_state_dict(tensors)
        return model

    return cfg, build


def _save_train_state(f: Path, optimizer: torch.optim.Optimizer, state: dict[str, Any]) -> None:
    sd = optimizer.state_dict()
    tensors, scalars = {}, {}
    for idx, st in sd["state"].items():
        for k, v in st.items():
            if torch.is_tensor(v):
                tensors[f"optim.{idx}.{k}"] = v.detach().cpu().contiguous()
            else:
                scalars[f"{idx}.{k}"] = v
    tensors["rng.torch"] = torch.get_rng_state()
    meta = {"format": FORMAT + "-train-state", "param_groups": json.dumps(sd["param_groups"]),
            "scalars": json.dumps(scalars), "train_state": json.dumps(state)}
    save_file(tensors, str(f), metadata=meta)


def load_train_state(directory: str | Path, optimizer: torch.optim.Optimizer) -> tuple[dict[str, Any], torch.Tensor]:
    """Restore ``optimizer`` from a checkpoint; returns (train_state dict, torch RNG state)."""
    f = Path(directory) / STATE_FILE
    try:
        with safe_open(str(f), framework="pt") as fh:
            meta = fh.metadata() or {}
        tensors = load_file(str(f))
    except (SafetensorError, OSError) as e:
        raise CheckpointError(f"cannot resume: {f} is missing or unreadable: {e}") from e
    if meta.get("format") != FORMAT + "-train-state":
        raise CheckpointError(f"{f} is not a {FORMAT} training state")
    state: dict[Any, dict[str, Any]] = {}
    for name, t in tensors.items():
        if name.startswith("optim."):
            _, idx, k = name.split(".", 2)
            state.setdefault(int(idx), {})[k] = t
    for key, v in json.loads(meta["scalars"]).items():
        idx, k = key.split(".", 1)
        state.setdefault(int(idx), {})[k] = v
    try:
        optimizer.load_state_dict({"state": state, "param_groups": json.loads(meta["param_groups"])})
    except (ValueError, KeyError) as e:
        raise CheckpointError(f"{f} does not fit this optimiser/model: {e}") from e
    return json.loads(meta["train_state"]), tensors["rng.torch"]

