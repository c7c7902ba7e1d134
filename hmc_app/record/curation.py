"""Which recordings of a folder are kept: the curation file beside them.

A folder of episodes (``recordings/NAME/``) may hold ``curation.json``, written by the
replay page's "Keep" and "Discard" buttons (`hmc replay`):

    {"version": 1, "episodes": {"episode_000003.mcap": "discarded", "episode_000004.mcap": "kept"}}

Episodes are named by file name, relative to the folder. `hmc data build FOLDER` leaves the
discarded ones out (and says how many); a file named on the command line is taken as given.
An episode not in the file is unmarked. The file is replaced atomically (written beside,
then renamed), so a crash never leaves half of it.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

from hmc_app.record.episode_meta import RecordingError

__all__ = ["CURATION_FILE", "discarded", "mark", "verdict"]

#: The curation file's name, in the folder of the episodes it marks.
CURATION_FILE = "curation.json"
_VERSION = 1
_VERDICTS = ("kept", "discarded")


def _read(folder: Path) -> dict[str, str]:
    path = folder / CURATION_FILE
    if not path.exists():
        return {}
    try:
        raw = json.loads(path.read_text())
        episodes = raw["episodes"]
        if raw.get("version") != _VERSION or not isinstance(episodes, dict):
            raise ValueError(f"version {raw.get('version')!r}")
        bad = [k for k, v in episodes.items() if v not in _VERDICTS]
        if bad:
            raise ValueError(f"unknown verdict for {bad[0]!r}")
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise RecordingError(f"{path}: not a curation file ({exc})") from None
    return {str(k): str(v) for k, v in episodes.items()}


def verdict(episode: str | Path) -> bool | None:
    """True if `episode` is marked kept, False if discarded, None if unmarked."""
    p = Path(episode)
    v = _read(p.parent).get(p.name)
    return None if v is None else v == "kept"


def mark(episode: str | Path, keep: bool) -> None:
    """Mark `episode` kept (keep=True) or discarded in its folder's curation file."""
    p = Path(episode)
    episodes = _read(p.parent)
    episodes[p.name] = "kept" if keep else "discarded"
    path = p.parent / CURATION_FILE
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps({"version": _VERSION, "episodes": dict(sorted(episodes.items()))}, indent=1))
    os.replace(tmp, path)


def discarded(folder: str | Path) -> set[str]:
    """File names of the episodes marked discarded in `folder`."""
    return {name for name, v in _read(Path(folder)).items() if v == "discarded"}
