"""Where local Minari datasets are: their root and an id's directory, found without reading
(or importing) anything that reads HDF5."""

from __future__ import annotations

import os
import re
from pathlib import Path

MAIN_DATA = Path("data") / "main_data.hdf5"
_VERSION = re.compile(r"^(?P<name>.+)-v(?P<version>\d+)$")


def minari_root() -> Path:
    """``$MINARI_DATASETS_PATH`` if set, else ``~/.minari/datasets`` (as minari itself does)."""
    env = os.environ.get("MINARI_DATASETS_PATH")
    return Path(env) if env else Path.home() / ".minari" / "datasets"


def find_minari(dataset_id: str, root: Path | None = None) -> Path | None:
    """Local dataset directory of ``dataset_id`` (one holding ``data/main_data.hdf5``), or None.

    An id without ``-vN`` picks the highest local version. Ids that try to leave the root
    (``..``, absolute) are never found.
    """
    root = Path(root) if root is not None else minari_root()
    parts = [p for p in dataset_id.strip().split("/") if p]
    if not parts or any(p in (".", "..") for p in parts) or dataset_id.startswith("/"):
        return None
    candidate = root.joinpath(*parts)
    if (candidate / MAIN_DATA).is_file():
        return candidate
    if _VERSION.match(parts[-1]):
        return None
    return _latest_version(candidate.parent, parts[-1])


def _latest_version(parent: Path, name: str) -> Path | None:
    """Highest ``<parent>/<name>-vN`` that holds main data, or None."""
    if not parent.is_dir():
        return None
    best: tuple[int, Path] | None = None
    for child in parent.iterdir():
        match = _VERSION.match(child.name)
        if match and match["name"] == name and (child / MAIN_DATA).is_file():
            version = int(match["version"])
            if best is None or version > best[0]:
                best = (version, child)
    return best[1] if best else None
