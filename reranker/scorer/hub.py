"""Hugging Face conventions for the scorer: ``PMAPScorer.save_pretrained``, ``from_pretrained``, ``push_to_hub``.

``huggingface_hub.ModelHubMixin`` with this project's checkpoint format (``reranker.scorer.checkpoint``):

- ``save_pretrained(folder)`` writes ``model.safetensors`` (weights, config, the calibration of the
  checkpoint it was loaded from, and the digest over all of them in its metadata), ``config.json``,
  ``calibration.json``, the metrics / dataset card of the checkpoint it was loaded from, and a
  ``README.md`` model card with YAML metadata (library, license, pipeline tag, tags);
- ``from_pretrained(name_or_path)`` takes a checkpoint folder, its ``model.safetensors``, or a Hub repo
  id already in the local Hub cache (``reranker.hub.resolve_pretrained``: nothing is downloaded);
- ``push_to_hub(repo_id)`` (the mixin's) uploads what ``save_pretrained`` writes.
"""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import TYPE_CHECKING, Any

from huggingface_hub import ModelCard, ModelHubMixin

from reranker.hub import LIBRARY_NAME, LICENSE, card, resolve_pretrained, strip_front_matter
from reranker.scorer.checkpoint import (
    CALIBRATION_FILE,
    MODEL_FILE,
    embed_calibration,
    read_calibration,
    save_checkpoint,
)

SIDE_FILES = ("calibration.json", "metrics.json", "DATASET.md")  # travel with the weights
TAGS = ["robotics", "lerobot", "trajectory-reranking", "pmap"]
TRAIN_HINT = "train a scorer with `reranker build-model` or `reranker scorer-train`"

USAGE = """## Use

```python
import reranker

rr = reranker.Reranker.from_pretrained("{ref}")  # feasibility filter + this scorer + Ruckig timing
result = rr.select(image, "put the coke can in the bowl", candidates, q_start=q)  # uint8 (H, W, 3); N x (T, 8); q [rad]

from reranker.scorer.model import PMAPScorer
p = PMAPScorer.from_pretrained("{ref}").score(image, "put the coke can in the bowl", candidates)  # (N,)
```
"""


class ScorerHubMixin(ModelHubMixin, library_name=LIBRARY_NAME, license=LICENSE, pipeline_tag="robotics",
                     tags=list(TAGS)):
    """The Hub surface of ``PMAPScorer`` (``self.model``: the ``PMAPModel`` with its ``cfg``)."""

    pretrained_dir: Path | None = None  # the folder it was loaded from (its side files are saved with it)
    if TYPE_CHECKING:  # what PMAPScorer provides (reranker.scorer.model imports this module)
        model: Any  # the PMAPModel

        @classmethod
        def from_checkpoint(cls, *args: Any, **kwargs: Any) -> Any: ...

    @classmethod
    def from_pretrained(cls, pretrained_model_name_or_path: str | Path, *, device: str = "cpu",
                        revision: str | None = None, cache_dir: str | Path | None = None, **kwargs):
        """A checkpoint folder, its ``model.safetensors``, or a Hub repo id in the local cache (no download)."""
        folder = resolve_pretrained(pretrained_model_name_or_path, required=MODEL_FILE, what="PMAP scorer",
                                    revision=revision, cache_dir=cache_dir, hint=TRAIN_HINT)
        scorer = cls.from_checkpoint(folder, device=device, **kwargs)
        scorer.pretrained_dir = folder
        return scorer

    def _save_pretrained(self, save_directory: Path) -> None:
        out = Path(save_directory)
        src = self.pretrained_dir
        calibration = read_calibration(src) if src is not None else None  # validated, before anything is written
        save_checkpoint(out, self.model, self.model.cfg)
        if calibration is not None:  # into the weights' metadata (covered by the digest) and calibration.json
            embed_calibration(out, calibration)
        if src is not None and src.resolve() != out.resolve():
            for name in SIDE_FILES:
                if name != CALIBRATION_FILE and (src / name).is_file():
                    shutil.copy2(src / name, out / name)
        (out / "README.md").write_text(self.model_card_text())

    def model_card_text(self, ref: str = "<this folder or owner/name>") -> str:
        """The model card: YAML metadata, the card of the checkpoint it was loaded from (else a summary of
        its config), and how to load it."""
        src = self.pretrained_dir
        if src is not None and (src / "README.md").is_file():
            body = strip_front_matter((src / "README.md").read_text())
        else:
            m, e = self.model.cfg.model, self.model.cfg.encoders
            body = (f"# PMAP scorer\n\nA PMAP trajectory-alignment scorer (MTF: S4 + transformer, TCI) for "
                    f"`{LIBRARY_NAME}`: p(aligned) of N candidate end-effector trajectories (T, 8) for one image "
                    f"and one instruction.\n\nd' = {m.d_model}, {m.n_heads} heads, text encoder `{e.text}`, image "
                    f"encoder `{e.image}`, images {tuple(e.image_size)}.\n")
        if "## Use" not in body:
            body = body.rstrip() + "\n\n" + USAGE.format(ref=ref)
        return card(body, tags=TAGS)

    def generate_model_card(self, *args, **kwargs) -> ModelCard:
        """The card ``save_pretrained`` writes (also what ``push_to_hub`` uploads)."""
        return ModelCard(self.model_card_text())
