"""Files the package ships and reads at run time: the configs (robots, scorer, dataset, studies).

Every config the library or a CLI default reads is package data: ``reranker/configs`` holds the
repository's ``configs/`` folder (a link to it in a checkout, copied files in a wheel), so a wheel
install reads the same files from ``site-packages`` and nothing reads by repository path. The
shipped checkpoints live inside the package too (``reranker/checkpoints/default``,
``reranker/lerobot_data/checkpoints/diffusion_pickup``).

A config argument (``--config``, ``load_config``, ``StudyConfig.from_yaml``) is a file path; when
no file exists there, the name of a shipped config is accepted, with or without the leading
``configs/`` (``configs/scorer/tiny.yaml`` or ``scorer/tiny.yaml``), so the README's commands run
from any directory.
"""

from __future__ import annotations

from pathlib import Path

from reranker.errors import AssetNotFoundError

CONFIGS = Path(__file__).resolve().parent / "configs"


def shipped_configs(kind: str) -> list[str]:
    """Names (``configs/<kind>/<name>.yaml``) of the shipped configs of one kind (``robots``, ``scorer``, ...)."""
    root = CONFIGS / kind
    return sorted(f"configs/{p.relative_to(CONFIGS).as_posix()}" for p in root.rglob("*.yaml")) if root.is_dir() else []


def _shipped(name: str | Path) -> Path | None:
    parts = Path(name).parts
    if not parts or Path(name).is_absolute() or ".." in parts:
        return None
    return CONFIGS.joinpath(*(parts[1:] if parts[0] == "configs" else parts))


def config_path(name_or_path: str | Path, *, directory: bool = False) -> Path:
    """The config file (or, with ``directory``, folder) ``name_or_path``: a path on disk if one exists there,
    else the shipped config of that name; raises ``AssetNotFoundError`` naming the shipped ones."""
    path = Path(name_or_path).expanduser()
    exists = path.is_dir() if directory else path.is_file()
    if exists:
        return path
    shipped = _shipped(name_or_path)
    if shipped is not None and (shipped.is_dir() if directory else shipped.is_file()):
        return shipped
    rel = shipped.relative_to(CONFIGS).parts if shipped is not None else ()
    kind = rel[0] if len(rel) > 1 and (CONFIGS / rel[0]).is_dir() else None
    listed = shipped_configs(kind) if kind else sorted(p.name for p in CONFIGS.iterdir() if p.is_dir())
    what = "folder" if directory else "file"
    raise AssetNotFoundError(f"no config {what} {str(name_or_path)!r} (looked in {Path.cwd()} and among the shipped "
                             f"configs in {CONFIGS}); shipped: {listed}")
