"""Hugging Face Hub conventions, offline: where a pretrained folder is, and its model card.

``resolve_pretrained(name_or_path)`` turns what a user passes to a ``from_pretrained`` into the local
folder that holds the files:

- a folder: itself (it must hold the expected file, e.g. ``model.safetensors``);
- a file inside such a folder (``.../model.safetensors``): that folder;
- a Hub repo id (``owner/name``): its snapshot in the local Hub cache (``HF_HUB_CACHE``, or
  ``cache_dir``), at ``revision`` (default ``main``). **Nothing is downloaded**: the lookup is
  ``snapshot_download(..., local_files_only=True)``, as with ``HF_HUB_OFFLINE=1``; a repo that is not
  cached fails with the command that fetches it (``hf download owner/name``).

``card(...)`` writes a model card: YAML metadata (``library_name``, ``license``, ``pipeline_tag``,
``tags``, ...) that the Hub reads, then a Markdown body.
"""

from __future__ import annotations

import re
from pathlib import Path

from reranker.errors import CheckpointError

LIBRARY_NAME = "lerobot_policy_reranker"
LICENSE = "apache-2.0"
REPO_ID = re.compile(r"^[A-Za-z0-9][\w.-]*/[\w.-]+$")  # owner/name


def resolve_pretrained(name_or_path: str | Path, *, required: str, what: str, revision: str | None = None,
                       cache_dir: str | Path | None = None, hint: str = "") -> Path:
    """The local folder holding ``required`` for ``name_or_path`` (see the module docstring); raises
    ``CheckpointError`` saying what was found and what to pass instead (``hint`` appended)."""
    try:
        return _resolve(name_or_path, required, what, revision, cache_dir)
    except CheckpointError as e:
        if not hint:
            raise
        raise CheckpointError(f"{e}; {hint}") from None


def _resolve(name_or_path, required: str, what: str, revision: str | None, cache_dir) -> Path:
    path = Path(name_or_path).expanduser()
    if path.is_dir():
        if (path / required).is_file():
            return path
        inside = sorted(str(p.parent) for p in path.glob(f"*/{required}"))[:3]
        hint = f"; the folders inside it that do: {inside}" if inside else ""
        raise CheckpointError(f"no {what} at {path}: the folder has no {required}; pass the folder that holds it{hint}")
    if path.is_file():
        if path.name == required:
            return path.parent
        raise CheckpointError(f"no {what} at {path}: it is a file; pass the folder that holds {required}"
                              + (f" ({path.parent} does)" if (path.parent / required).is_file() else ""))
    text = str(name_or_path)
    if not REPO_ID.match(text):
        raise CheckpointError(f"no {what} at {text!r}: no such folder or file, and not a Hub repo id (owner/name)")
    # the Hub client is imported where it is used (ARCHITECTURE.md): `import reranker` loads this module
    from huggingface_hub import constants, snapshot_download
    from huggingface_hub.errors import LocalEntryNotFoundError

    try:
        folder = Path(snapshot_download(text, revision=revision, cache_dir=cache_dir, local_files_only=True))
    except LocalEntryNotFoundError:
        cache = cache_dir or constants.HF_HUB_CACHE
        raise CheckpointError(
            f"no {what} at {text!r}: no such folder here, and the Hub repo {text!r} (revision {revision or 'main'}) is "
            f"not in the local Hub cache {cache}; nothing is downloaded at run time: fetch it once with "
            f"`hf download {text}`" + (f" --revision {revision}" if revision else "") + ", or pass a local folder"
        ) from None
    if not (folder / required).is_file():
        raise CheckpointError(f"no {what} at {text!r}: its cached snapshot {folder} has no {required}")
    return folder


def card(body: str, *, tags: list[str], library_name: str = LIBRARY_NAME, pipeline_tag: str = "robotics",
         **metadata) -> str:
    """A model card: YAML front matter (``huggingface_hub.ModelCardData``) then ``body`` (Markdown)."""
    # the Hub client is imported where it is used (ARCHITECTURE.md)
    from huggingface_hub import ModelCardData

    data = ModelCardData(library_name=library_name, license=LICENSE, pipeline_tag=pipeline_tag,
                         tags=sorted(set(tags)), **metadata)
    return f"---\n{data.to_yaml()}\n---\n\n{strip_front_matter(body).lstrip()}"


def strip_front_matter(text: str) -> str:
    """``text`` without a leading YAML front matter block (``---`` ... ``---``)."""
    if text.startswith("---\n"):
        end = text.find("\n---", 4)
        if end >= 0:
            return text[end + 4:].lstrip("\n")
    return text
