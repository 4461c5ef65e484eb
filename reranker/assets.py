"""Locate robot description files shipped by the ``example-robot-data`` distribution.

example-robot-data ships data only (no Python module): its robots live under the
installed cmeel prefix, ``<site-packages>/cmeel.prefix/share/example-robot-data/robots``.
We find that folder through the distribution's own file list, never a hard-coded path.
"""

from __future__ import annotations

import functools
import importlib.metadata
from pathlib import Path

from reranker.errors import AssetNotFoundError

_DISTRIBUTION = "example-robot-data"
_ROBOTS_SUFFIX = ("share", "example-robot-data", "robots")


@functools.cache
def example_robot_data_dir() -> Path:
    """Return ``.../share/example-robot-data/robots`` of the installed distribution."""
    try:
        dist = importlib.metadata.distribution(_DISTRIBUTION)
    except importlib.metadata.PackageNotFoundError as e:
        raise AssetNotFoundError(
            f"the '{_DISTRIBUTION}' distribution is not installed; `pip install {_DISTRIBUTION}`"
        ) from e
    for file in dist.files or ():
        parts = file.parts
        for i in range(len(parts) - len(_ROBOTS_SUFFIX)):
            if parts[i : i + len(_ROBOTS_SUFFIX)] == _ROBOTS_SUFFIX:
                root = Path(str(dist.locate_file(Path(*parts[: i + len(_ROBOTS_SUFFIX)]))))
                if root.is_dir():
                    return root.resolve()
    raise AssetNotFoundError(
        f"'{_DISTRIBUTION}' is installed but lists no '{'/'.join(_ROBOTS_SUFFIX)}' folder"
    )


def robot_file(relative: str) -> Path:
    """Return a file under the robots folder, e.g. ``panda_description/urdf/panda.urdf``."""
    path = example_robot_data_dir() / relative
    if not path.is_file():
        available = sorted(p.name for p in example_robot_data_dir().iterdir() if p.is_dir())
        raise AssetNotFoundError(
            f"no file '{relative}' in {example_robot_data_dir()}; robot folders available: {available}"
        )
    return path


def resolve_package_uri(uri: str) -> Path:
    """Map ``package://example-robot-data/robots/<rest>`` (as the URDFs write mesh paths) to a file."""
    prefix = "package://example-robot-data/robots/"
    if not uri.startswith(prefix):
        raise AssetNotFoundError(f"mesh path '{uri}' does not start with '{prefix}'")
    return robot_file(uri[len(prefix) :])
