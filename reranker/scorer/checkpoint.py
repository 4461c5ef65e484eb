"""Checkpoints of the scorer: safetensors weights with their config, validated on load; no pickle.

A checkpoint is a directory:

- ``model.safetensors``: the weights; metadata ``format``, ``version``, ``config`` (the full
  ``ScorerConfig`` as JSON), ``feature_spec`` (encoder widths, token counts and names), ``calibration``
  (once calibrated: the temperature-scaling report) and ``sha256``: a digest of every tensor's name,
  dtype, shape and bytes *and of every other metadata entry* (version 2; version 1 covered the tensors
  only and is still read, with a warning);
- ``config.json``: the same config, for people (it must agree with the metadata);
- ``calibration.json`` (once calibrated): the same calibration, for people (it must agree with the
  metadata; ``reranker.calibration.calibrate_checkpoint`` writes both);
- ``train_state.safetensors`` (optional): the optimiser's tensors, the RNG state, and in its metadata the
  epoch, step, best validation accuracy and history: what ``train --resume`` needs.

``read_checkpoint`` and ``reranker.scorer.model.load_model`` refuse, with a ``CheckpointError`` that says what
is wrong: a missing or unreadable file,
a foreign format, a digest mismatch (corruption, or an edited config or calibration), a ``config.json``
that disagrees with the weights or is not valid UTF-8 JSON, a config that fails validation, encoders whose
features differ from those the model was trained on, and weights whose names or shapes do not fit the
model the config builds. ``read_calibration`` validates the calibration (a finite temperature > 0).
A digest detects corruption and edits, not a forger who recomputes it: what a checkpoint can make the
code do is bounded separately (no pickle, no remote code unless the caller passes ``trust_remote_code``).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import warnings
from pathlib import Path
from typing import Any

import torch
from safetensors import SafetensorError
from safetensors.torch import load_file, safe_open, save_file

from reranker.errors import CheckpointError, RerankerError, RerankerWarning
from reranker.scorer.config import ScorerConfig, from_dict, to_dict

FORMAT = "pmap-scorer"
VERSION = "2"  # 2: the digest covers the metadata too; 1: the tensors only (read with a warning)
LEGACY_VERSIONS = ("1",)
MODEL_FILE, CONFIG_FILE, STATE_FILE = "model.safetensors", "config.json", "train_state.safetensors"
CALIBRATION_FILE = "calibration.json"
MAX_TEMPERATURE = 1000.0  # a calibration temperature above this is not a calibration (fit bounds: [0.05, 20])


def tensor_digest(tensors: dict[str, torch.Tensor]) -> str:
    h = hashlib.sha256()
    for name in sorted(tensors):
        t = tensors[name].detach().cpu().contiguous()
        h.update(f"{name}\0{t.dtype}\0{tuple(t.shape)}\0".encode())
        h.update(t.reshape(-1).view(torch.uint8).numpy().tobytes() if t.numel() else b"")  # a 0-d one too
    return h.hexdigest()


def checkpoint_digest(tensors: dict[str, torch.Tensor], meta: dict[str, str]) -> str:
    """Version 2's digest: ``tensor_digest`` and every metadata entry but ``sha256`` (name, length, value)."""
    h = hashlib.sha256(tensor_digest(tensors).encode())
    for key in sorted(k for k in meta if k != "sha256"):
        value = meta[key]
        h.update(f"{len(key)}:{key}\0{len(value)}:".encode() + value.encode("utf-8", "surrogatepass"))
    return h.hexdigest()


def _write_model_file(f: Path, tensors: dict[str, torch.Tensor], meta: dict[str, str]) -> None:
    """Write the weights with ``meta`` and its digest, atomically (temp file + rename)."""
    meta = {**{k: v for k, v in meta.items() if k != "sha256"}, "format": FORMAT, "version": VERSION}
    meta["sha256"] = checkpoint_digest(tensors, meta)
    tmp = f.with_name(f".{f.name}.{os.getpid()}.tmp")
    save_file(tensors, str(tmp), metadata=meta)
    os.replace(tmp, f)


def save_checkpoint(directory: str | Path, model: torch.nn.Module, cfg: ScorerConfig, *,
                    optimizer: torch.optim.Optimizer | None = None, train_state: dict[str, Any] | None = None) -> Path:
    """Write ``directory`` (created if needed); returns it."""
    out = Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    tensors = {k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()}
    spec: Any = model.spec  # a PMAPModel's FeatureSpec (nn.Module types an attribute as Tensor | Module)
    meta = {"config": json.dumps(to_dict(cfg)), "feature_spec": json.dumps(dataclasses.asdict(spec))}
    _write_model_file(out / MODEL_FILE, tensors, meta)
    (out / CONFIG_FILE).write_text(json.dumps(to_dict(cfg), indent=2) + "\n")
    (out / CALIBRATION_FILE).unlink(missing_ok=True)  # new weights: an old calibration no longer applies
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
    version = meta.get("version")
    if version != VERSION and version not in LEGACY_VERSIONS:
        raise CheckpointError(f"{f} has checkpoint version {version!r}; this code reads {(VERSION, *LEGACY_VERSIONS)}")
    if version in LEGACY_VERSIONS:
        digest, covers = tensor_digest(tensors), "tensor"
        warnings.warn(f"{f} is a version-{version} checkpoint: its digest covers the tensors only, not its config "
                      "or calibration; re-save it with "
                      f"reranker.scorer.checkpoint.upgrade_checkpoint({str(f.parent)!r})",
                      RerankerWarning, stacklevel=3)
    else:
        digest, covers = checkpoint_digest(tensors, meta), "tensor and metadata"
    if digest != meta.get("sha256"):
        raise CheckpointError(f"{f} is corrupt or was edited: {covers} digest {digest[:12]} != recorded "
                              f"{str(meta.get('sha256'))[:12]}")
    return meta, tensors


def upgrade_checkpoint(directory: str | Path) -> Path:
    """Re-save a version-1 checkpoint as version 2 (same tensors; the digest then also covers the config,
    the feature spec and the calibration, which is embedded from ``calibration.json`` after validation)."""
    d = Path(directory)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RerankerWarning)
        meta, tensors = _read_model_file(d)
        _parse_config(d, meta)
        cal = read_calibration(d, meta) if "calibration" not in meta else None
    meta = dict(meta)
    if cal is not None:
        meta["calibration"] = json.dumps(cal)
    _write_model_file(d / MODEL_FILE, tensors, meta)
    return d


def embed_calibration(directory: str | Path, report: dict[str, Any]) -> None:
    """Store a calibration ``report`` (with ``temperature``) in the weights' metadata, covered by the digest,
    and in ``calibration.json`` for people."""
    d = Path(directory)
    cal = _valid_calibration(report, "calibration report")
    meta, tensors = _read_model_file(d)
    _write_model_file(d / MODEL_FILE, tensors, {**meta, "calibration": json.dumps(cal)})
    (d / CALIBRATION_FILE).write_text(json.dumps(cal, indent=2) + "\n")


def _reject_constant(name: str):
    raise ValueError(f"{name} is not a number JSON allows")


def _loads(text: str | bytes, where: str) -> Any:
    """Strict JSON: valid UTF-8, no NaN/Infinity, nesting the parser can handle; else a CheckpointError."""
    try:
        if isinstance(text, bytes):
            text = text.decode("utf-8")
        return json.loads(text, parse_constant=_reject_constant)
    except UnicodeDecodeError as e:
        raise CheckpointError(f"{where} is not valid UTF-8 text: {e}") from None
    except RecursionError:
        raise CheckpointError(f"{where} is nested too deeply to be a config or calibration") from None
    except ValueError as e:  # JSONDecodeError and the rejected constants
        raise CheckpointError(f"{where} is not valid JSON: {e}") from None


def _valid_calibration(cal: Any, where: str) -> dict[str, Any]:
    if not isinstance(cal, dict) or "temperature" not in cal:
        raise CheckpointError(f"{where} must be a JSON object with a 'temperature'; got {type(cal).__name__}")
    t = cal["temperature"]
    if isinstance(t, bool) or not isinstance(t, (int, float)) or not math.isfinite(t) or not 0 < t <= MAX_TEMPERATURE:
        raise CheckpointError(f"{where}: temperature must be a finite number in (0, {MAX_TEMPERATURE:g}]; got {t!r}")
    return {**cal, "temperature": float(t)}


def read_calibration(path: str | Path, meta: dict[str, str] | None = None) -> dict[str, Any] | None:
    """The checkpoint's validated calibration (``temperature`` > 0, finite), or None if it has none.

    Version 2 keeps it in the weights' metadata (covered by the digest); ``calibration.json`` must then
    agree with it, and one that the metadata lacks is refused (it was added after the digest was made).
    A version-1 checkpoint's ``calibration.json`` is read as it is (not covered by any digest).
    """
    path = Path(path)
    d = path if path.is_dir() else path.parent
    if meta is None:
        try:
            with safe_open(str(d / MODEL_FILE), framework="pt") as fh:
                meta = fh.metadata() or {}
        except (SafetensorError, OSError) as e:
            raise CheckpointError(f"no readable checkpoint at {d}: {e}") from e
    side = d / CALIBRATION_FILE
    side_cal = _valid_calibration(_loads(side.read_bytes(), str(side)), str(side)) if side.is_file() else None
    if "calibration" not in meta:
        if side_cal is not None and meta.get("version") not in LEGACY_VERSIONS:
            raise CheckpointError(f"{side} is not covered by the checkpoint's digest (the weights carry no "
                                  "calibration): recalibrate with reranker.calibration.calibrate_checkpoint")
        return side_cal
    cal = _valid_calibration(_loads(meta["calibration"], f"{d / MODEL_FILE} metadata 'calibration'"),
                             f"{d / MODEL_FILE} metadata 'calibration'")
    if side_cal is not None and side_cal["temperature"] != cal["temperature"]:
        raise CheckpointError(f"{side} (temperature {side_cal['temperature']}) disagrees with the calibration the "
                              f"weights carry ({cal['temperature']}); refusing to guess which is right")
    return cal


def read_config(path: str | Path) -> ScorerConfig:
    """The validated config stored with a checkpoint."""
    meta, _ = _read_model_file(Path(path))
    return _parse_config(Path(path), meta)


def _parse_config(path: Path, meta: dict[str, str]) -> ScorerConfig:
    if "config" not in meta:
        raise CheckpointError(f"checkpoint {path} holds no config in its metadata")
    try:
        cfg = from_dict(ScorerConfig, _loads(meta["config"], f"checkpoint {path} metadata 'config'"))
    except CheckpointError:
        raise
    except (RerankerError, TypeError, ValueError, RecursionError) as e:
        raise CheckpointError(f"checkpoint {path} holds an invalid config: {e}") from e
    side = path / CONFIG_FILE if path.is_dir() else path.with_name(CONFIG_FILE)
    if side.is_file():
        try:
            other = from_dict(ScorerConfig, _loads(side.read_bytes(), str(side)))
        except CheckpointError:
            raise
        except (RerankerError, TypeError, ValueError, RecursionError) as e:
            raise CheckpointError(f"{side} is not a valid config: {e}") from e
        if other.architecture_dict() != cfg.architecture_dict():
            diff = _diff(other.architecture_dict(), cfg.architecture_dict())
            raise CheckpointError(f"{side} does not match the weights' config at {diff}; refusing to load")
    return cfg


def _diff(a: Any, b: Any, prefix: str = "") -> list[str]:
    if isinstance(a, dict) and isinstance(b, dict):
        return [d for k in sorted(set(a) | set(b)) for d in _diff(a.get(k), b.get(k), f"{prefix}.{k}".lstrip("."))]
    return [] if a == b else [f"{prefix}: {a!r} vs {b!r}"]


def read_checkpoint(path: str | Path, *, expected: ScorerConfig | None = None
                    ) -> tuple[ScorerConfig, dict[str, Any], dict[str, torch.Tensor]]:
    """-> (cfg, the stored feature spec as a dict, the weights) of a validated checkpoint file; the model is
    built from them by ``reranker.scorer.model.load_model``.

    ``expected``: refuse a checkpoint whose architecture differs from this config.
    """
    path = Path(path)
    meta, tensors = _read_model_file(path)
    cfg = _parse_config(path, meta)
    if expected is not None and expected.architecture_dict() != cfg.architecture_dict():
        raise CheckpointError(f"checkpoint {path} was built with another config: "
                              f"{_diff(expected.architecture_dict(), cfg.architecture_dict())}")
    if "feature_spec" not in meta:
        raise CheckpointError(f"checkpoint {path} has no valid feature_spec: 'feature_spec'")
    spec = _loads(meta["feature_spec"], f"checkpoint {path} metadata 'feature_spec'")
    return cfg, spec, tensors


def check_fits(path: Path, want: dict[str, torch.Tensor], tensors: dict[str, torch.Tensor]) -> None:
    missing, unexpected = sorted(set(want) - set(tensors)), sorted(set(tensors) - set(want))
    shapes = [f"{k}: {tuple(tensors[k].shape)} vs {tuple(want[k].shape)}" for k in sorted(set(want) & set(tensors))
              if tuple(tensors[k].shape) != tuple(want[k].shape)]
    if missing or unexpected or shapes:
        raise CheckpointError(f"checkpoint {path} does not fit its config: missing {missing[:5]}, "
                              f"unexpected {unexpected[:5]}, shape mismatches {shapes[:5]}")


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

