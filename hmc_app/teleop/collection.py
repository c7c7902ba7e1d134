"""Collecting a dataset from the page, episode after episode, with no typing beyond its name.

A collection is a folder ``recordings/NAME/`` of numbered episodes
(``episode_000001.mcap``, ``episode_000002.mcap``, ...; a number is never reused, so
nothing is overwritten) and its index ``collection.jsonl``, one line per saved episode:

    {"episode": "episode_000007.mcap", "success": true, "outcome": "checker",
     "seconds": 12.4, "inputs": 31, "driven": false, "flags": [], "task": "lift_bottle",
     "variation": "seen", "seed": 7, "saved": "2026-12-17T16:40:02"}

``outcome`` says where the success came from: the task checker at the moment of saving
("checker"), or the operator's Mark success / Mark failure ("operator"). ``inputs`` counts
the operator's hand-target moves (gizmo drags) during the episode and ``driven``
whether a script or a policy drove it; an episode shorter than `MIN_EPISODE_SECONDS` or
with neither is flagged (kept, but listed, so the operator can discard it later). The
folder is what ``hmc data build recordings/NAME`` reads.

"Save and next" saves the episode, resets the scene with the next seed and, when asked,
starts recording the next episode at once.
"""

from __future__ import annotations

import json
import re
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from hmc_app.teleop.recording import RecordingControl, sanitize_episode_name

__all__ = ["EpisodeCollection", "CollectionTotals", "MIN_EPISODE_SECONDS", "INDEX", "episode_name"]

#: An episode shorter than this [s of simulated time] is flagged "too short".
MIN_EPISODE_SECONDS = 2.0
#: The collection's index file, in its folder.
INDEX = "collection.jsonl"

_EPISODE = re.compile(r"^episode_(\d{6})\.mcap$")


def episode_name(number: int) -> str:
    """The file name of episode `number` (1, 2, ...)."""
    return f"episode_{number:06d}"


@dataclass(frozen=True)
class CollectionTotals:
    """episodes, successes, flagged: counts of saved episodes; seconds: their simulated time."""

    episodes: int = 0
    successes: int = 0
    flagged: int = 0
    seconds: float = 0.0


class EpisodeCollection:
    """The dataset being collected through `recording` (one episode at a time).

    reset(seed): rebuild the scene with that seed (the page's scene reset); inputs(): the
    operator's hand-target moves so far (`TeleopEngine.operator_inputs`); driven(): whether a
    script or a policy drives the robot now."""

    def __init__(
        self,
        recording: RecordingControl,
        reset: Callable[[int], None],
        *,
        inputs: Callable[[], int],
        driven: Callable[[], bool],
    ) -> None:
        self.recording = recording
        self._reset = reset
        self._inputs = inputs
        self._driven = driven
        self.name: str | None = None
        self.folder: Path | None = None
        self._start_inputs = 0
        self._start_time = 0.0
        self._was_driven = False
        self.last_row: dict | None = None

    # -- the folder -------------------------------------------------------------------------
    def open(self, name: str) -> Path:
        """Collect into ``recordings/NAME/`` (made if new; an existing one is continued)."""
        stem = sanitize_episode_name(name)
        folder = self.recording.path_for(stem).with_suffix("")  # checked to stay in recordings/
        folder.mkdir(parents=True, exist_ok=True)
        self.name, self.folder = stem, folder
        return folder

    def rows(self) -> list[dict]:
        """The index's rows (lines a crash cut short are skipped)."""
        if self.folder is None or not (self.folder / INDEX).is_file():
            return []
        out = []
        for line in (self.folder / INDEX).read_text().splitlines():
            try:
                out.append(json.loads(line))
            except json.JSONDecodeError:
                continue
        return out

    def totals(self) -> CollectionTotals:
        rows = self.rows()
        return CollectionTotals(
            len(rows),
            sum(bool(r.get("success")) for r in rows),
            sum(bool(r.get("flags")) for r in rows),
            sum(float(r.get("seconds", 0.0)) for r in rows),
        )

    def next_number(self) -> int:
        """One above every episode number the folder holds or its index names."""
        if self.folder is None:
            return 1
        taken = [int(m.group(1)) for p in self.folder.iterdir() if (m := _EPISODE.match(p.name))]
        taken += [int(m.group(1)) for r in self.rows() if (m := _EPISODE.match(str(r.get("episode", ""))))]
        return max(taken, default=0) + 1

    # -- episodes ---------------------------------------------------------------------------
    @property
    def recording_episode(self) -> bool:
        """An episode of this collection is being recorded."""
        rc = self.recording
        return rc.recording and rc.path is not None and self.folder is not None and rc.path.parent == self.folder

    def start(self) -> Path:
        """Record the next numbered episode (the collection must be open)."""
        if self.folder is None or self.name is None:
            raise RuntimeError("open a dataset first (type its name)")
        engine = self.recording.engine
        path = self.recording.start(episode_name(self.next_number()), folder=self.name)
        self._start_inputs = self._inputs()
        self._start_time = float(engine.sim.time)
        self._was_driven = self._driven()
        return path

    def note_tick(self) -> None:
        """Called now and then while recording: remembers whether a script or policy drove."""
        self._was_driven = self._was_driven or self._driven()

    def save(self) -> dict:
        """Save the episode being recorded and append its row to the index; returns the row."""
        if not self.recording_episode:
            raise RuntimeError("no episode of this dataset is being recorded")
        engine = self.recording.engine
        seconds = float(engine.sim.time) - self._start_time
        inputs = self._inputs() - self._start_inputs
        driven = self._was_driven or self._driven()
        operator = self.recording.outcome is not None
        path = self.recording.stop()
        assert path is not None and self.folder is not None
        result = self.recording.last_result or {}
        flags = []
        if seconds < MIN_EPISODE_SECONDS:
            flags.append(f"too short ({seconds:.1f} s)")
        if inputs == 0 and not driven:
            flags.append("no operator input")
        row = {
            "episode": path.name,
            "success": bool(result.get("success")),
            "outcome": "operator" if operator else "checker",
            "seconds": round(seconds, 3),
            "inputs": int(inputs),
            "driven": bool(driven),
            "flags": flags,
            "task": engine.task_name,
            "variation": engine.variation,
            "seed": int(engine.seed),
            "saved": time.strftime("%Y-%m-%dT%H:%M:%S"),
        }
        with open(self.folder / INDEX, "a") as f:
            f.write(json.dumps(row) + "\n")
        self.last_row = row
        return row

    def save_and_next(self, *, record_next: bool = True) -> dict:
        """Save, reset the scene with the next seed and, with `record_next`, start recording
        the next episode; returns the saved episode's row."""
        row = self.save()
        self._reset(int(self.recording.engine.seed) + 1)
        if record_next:
            self.start()
        return row

    def discard(self) -> None:
        """Drop the episode being recorded (its number stays free) and reset the same scene."""
        if self.recording_episode:
            self.recording.discard()
        self._reset(int(self.recording.engine.seed))

    def summary(self) -> str:
        """One Markdown line for the page: counts, minutes, the next episode."""
        if self.folder is None:
            return "No dataset open: type a name and press **Record episode**."
        t = self.totals()
        now = f"recording `{self.recording.path.name}`" if self.recording_episode and self.recording.path else "idle"
        text = (
            f"Dataset `{self.name}`: **{t.episodes}** episode{'' if t.episodes == 1 else 's'}, **{t.successes}** successful, "
            f"{t.seconds / 60:.1f} min" + (f", {t.flagged} flagged" if t.flagged else "") + f" | {now}"
        )
        if self.last_row is not None:
            r = self.last_row
            verdict = "success" if r["success"] else "failure"
            text += f"  \nlast: `{r['episode']}` {verdict} ({r['outcome']})"
            if r["flags"]:
                text += " ⚠️ " + "; ".join(r["flags"])
        return text
