"""`build_dataset` (``hmc data build``): episode recordings to a dataset directory, written
atomically (the format is in `hmc_app.dataset.dataset`)."""

from __future__ import annotations

import datetime as _dt
import json
import math
import os
import shutil
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from hmc_app.dataset.action_layout import ACTION_LAYOUT, EXPERTS, WHOLE_BODY_FIELDS
from hmc_app.dataset.dataset import (
    ARRAYS,
    DATASET_FORMAT,
    DATASET_SCHEMA_VERSION,
    PROPRIO_LAYOUT,
    is_dataset,
    proprio_slices,
)
from hmc_app.dataset.episode_samples import SampleSettings, episode_samples, intervention_segments
from hmc_app.dataset.output_folder import check_out, move_into_place, staging_folder
from hmc_app.dataset.statistics import DatasetStats
from hmc_app.errors import ConfigError, DatasetError
from hmc_app.record.curation import CURATION_FILE, discarded
from hmc_app.record.episode_meta import RecordingError
from hmc_app.record.episode_reader import episode_files
from hmc_app.vocabulary import UNNAMED_ESTIMATE, PalmEstimate

__all__ = ["build_dataset", "collect_recordings"]


def collect_recordings(paths: Sequence[str | Path]) -> list[Path]:
    """The episode files named by `paths`: files as given, directories expanded to their
    ``*.mcap`` files (sorted, not recursive) less those their curation file marks discarded
    (`hmc_app.record.curation`, the replay page's "Discard"). Raises `DatasetError` for an
    empty list, a missing path, a directory without recordings (or with every one
    discarded), a bad curation file, or a file named twice."""
    if not paths:
        raise DatasetError("no recordings given: name one or more MCAP files or folders of them")
    try:
        named = episode_files(paths)
        dropped = {folder: discarded(folder) for folder in {f for _, f in named if f is not None}}
    except RecordingError as exc:
        raise DatasetError(str(exc)) from None
    out = [p for p, folder in named if folder is None or p.name not in dropped[folder]]
    for folder in dropped:
        if not any(p.parent == folder for p in out):
            raise DatasetError(f"{folder}: every recording in the folder is marked discarded ({CURATION_FILE})")
    seen: dict[Path, Path] = {}
    for p in out:
        key = p.resolve()
        if key in seen:
            raise DatasetError(f"{p}: recording given twice (would duplicate its samples)")
        seen[key] = p
    return out


def _check_inputs(files: list[Path], recover: bool) -> PalmEstimate:
    """Fail on the first unusable file, or on recordings of two palm-wrench solves or two
    observer gains, before any building starts; returns the recordings' one estimate."""
    from hmc_app.record import check_recording

    solves: set[str] = set()
    gains: set[float] = set()
    for p in files:
        report = check_recording(p)  # RecordingError (an HmcError) for missing / not MCAP / foreign files
        estimate = _estimate(p, report.meta)
        solves.add(estimate.solve)
        gains.add(estimate.observer_gain)
        if not report.closed_cleanly and not recover:
            raise DatasetError(
                f"{p}: the recording was not closed cleanly ({report.problem or 'no result record'}); "
                f"pass --recover (recover=True) to use its {report.chunks} complete chunks, "
                f"or leave it out"
            )
    if len(solves) > 1:
        raise DatasetError(
            f"the recordings mix palm-wrench solves ({', '.join(sorted(solves))}): their estimated palm wrenches, part "
            "of the proprioception, mean different things; build one dataset per solve"
        )
    if len(gains) > 1:
        raise DatasetError(
            f"the recordings mix observer gains ({', '.join(f'{g:g} 1/s' for g in sorted(gains))}): their estimated "
            "palm wrenches, part of the proprioception, follow contact at different speeds; build one dataset per gain"
        )
    return estimate


def _estimate(path: Path | None, meta: dict) -> PalmEstimate:
    """A recording's palm-wrench estimate (solve and momentum-observer gain K_o [1/s]); a
    part a recording made before its key does not name is `UNNAMED_ESTIMATE`'s."""
    solve = meta.get("palm_wrench_solve") or UNNAMED_ESTIMATE.solve
    raw = meta.get("observer_gain")
    try:
        gain = float(raw) if raw else UNNAMED_ESTIMATE.observer_gain
    except ValueError:
        gain = float("nan")
    try:
        return PalmEstimate(solve, gain)
    except ConfigError as exc:
        where = f"{path}: " if path is not None else ""
        raise DatasetError(f"{where}its palm-wrench estimate metadata is unusable: {exc}") from None


def _check_out(out: Path, overwrite: bool) -> None:
    check_out(out, overwrite, holds=is_dataset, kind="a dataset", other="an hmc dataset")


def build_dataset(
    recordings: Sequence[str | Path],
    out: str | Path,
    *,
    rate: float = 25.0,
    image_size: int = 96,
    chunk: int = 16,
    position_only: bool = False,
    recover: bool = False,
    router_tau: float = 0.2,
    overwrite: bool = False,
    successful_only: bool = False,
    interventions_only: bool = False,
    workers: int = 1,
    log: Callable[[str], None] | None = None,
) -> Path:
    """Build a dataset from episode recordings into the directory `out` (see the module
    docstring for what it holds) and return its path.

    rate: policy rate [Hz] (0 < rate <= the control rate); image_size: side of the stored
    square image [px]; chunk: default action-chunk length K of the loader; position_only:
    build as position-only pretraining data; recover: use the complete chunks of
    recordings that were not closed cleanly (otherwise they are an error); router_tau:
    time constant of the router target's low-pass filter [s]; overwrite: replace an
    existing dataset at `out`; successful_only: skip episodes whose recorded result is not
    a success (listed under ``skipped`` in meta.json); interventions_only: keep only the
    operator's corrections of a policy (`intervention_segments`: from a takeover to the hand
    back, by the recordings' ``control`` events), each one an episode of the dataset
    (``intervention`` in its entry, the DAgger-style correction data); workers: processes reading the
    recordings in parallel (the dataset is the same for any number); log: called with one
    line per episode, in the recordings' order.

    Raises `DatasetError` / `RecordingError` (both `HmcError`) for bad inputs before
    anything is written; a build that fails later leaves nothing at `out`.
    """
    if not (isinstance(rate, (int, float)) and math.isfinite(rate) and 0 < rate <= 500):
        raise ConfigError(f"--rate must be in (0, 500] Hz (the control rate is 500 Hz), got {rate}")
    if not (isinstance(image_size, int) and 8 <= image_size <= 1024):
        raise ConfigError(f"--image-size must be an integer in [8, 1024] px, got {image_size}")
    if not (isinstance(chunk, int) and chunk >= 1):
        raise ConfigError(f"--chunk must be an integer >= 1, got {chunk}")
    if not (math.isfinite(router_tau) and router_tau >= 0):
        raise ConfigError(f"--router-tau must be >= 0 s, got {router_tau}")
    if not (isinstance(workers, int) and workers >= 1):
        raise ConfigError(f"--workers must be an integer >= 1, got {workers}")
    files = collect_recordings(recordings)
    out = Path(out)
    _check_out(out, overwrite)
    estimate = _check_inputs(files, recover)
    settings = SampleSettings(
        float(rate),
        int(image_size),
        int(chunk),
        bool(position_only),
        bool(recover),
        float(router_tau),
        bool(successful_only),
        bool(interventions_only),
    )
    log = log or (lambda line: None)
    left_out = sum(len({q.name for q in Path(r).glob("*.mcap")} & discarded(r)) for r in recordings if Path(r).is_dir())
    if left_out:
        log(f"left out {left_out} recording(s) marked discarded ({CURATION_FILE})")

    tmp = staging_folder(out)
    try:
        _build_into(tmp, files, settings, estimate, log, workers)
        move_into_place(tmp, out, holds=is_dataset)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out


def _read_part(job: tuple[int, Path, SampleSettings, Path]) -> dict[str, Any]:
    """Read recording `i` and save its arrays as parts/<i>.<name>.npy (one worker's job);
    returns what the builder needs to know of it, or why it is skipped."""
    from hmc_app.record import read_episode

    i, p, s, parts = job
    ep = read_episode(p, recover=s.recover)
    if s.successful_only and not (ep.result or {}).get("success"):
        return {"skipped": "not a successful episode", "log": f"{p}: skipped (not successful)"}
    if len(ep.command) and (len(ep.profiles) == 0 or len(ep.whole_body) == 0):
        raise DatasetError(
            f"{p}: the recording has operator commands but no "
            f"{'profiles' if len(ep.profiles) == 0 else 'whole-body'} messages"
        )
    try:
        arrays = episode_samples(ep, s)
    except KeyError as exc:
        raise DatasetError(f"{p}: the recording lacks a field the dataset needs ({exc.args[0]})") from None
    if arrays is None:
        return {"skipped": "no operator command in the recording", "log": f"{p}: skipped (no operator command)"}
    non_position = int(arrays.pop("_non_position"))
    phases = arrays.pop("_phases")
    n_all = len(arrays["time"])
    segments = [(0, n_all)]
    if s.interventions_only:
        segments = intervention_segments(ep, arrays["time"])
        if not segments:
            return {"skipped": "no operator intervention", "log": f"{p}: skipped (no operator intervention)"}
    for name, arr in arrays.items():
        np.save(parts / f"{i:06d}.{name}.npy", arr)
    n = sum(hi - lo for lo, hi in segments)
    meta, result = ep.meta, ep.result or {}
    tag = "" if ep.closed_cleanly else " (recovered)"
    if s.interventions_only:
        tag += f", {len(segments)} intervention(s)"
    estimate = _estimate(p, meta)
    entry = {
        "file": str(p.resolve()),
        "name": p.stem,
        "task": meta.get("task"),
        "variation": meta.get("variation"),
        "seed": meta.get("seed"),
        "source": meta.get("source"),
        "operator": meta.get("operator"),
        "robot_sha256": meta.get("robot_sha256"),
        "software_version": meta.get("software_version"),
        "recording_schema_version": meta.get("schema_version"),
        "success": ep.success,
        "stages": result.get("stages", {}),
        "closed_cleanly": ep.closed_cleanly,
        "position_only": s.position_only,
        "palm_wrench_solve": estimate.solve,
        "observer_gain": estimate.observer_gain,
        "duration": ep.duration,
        "phases": phases,
    }
    episodes = []
    for k, (lo, hi) in enumerate(segments):
        counts = np.bincount(arrays["modality"][lo:hi], minlength=len(EXPERTS))
        whole = (lo, hi) == (0, n_all)
        episodes.append(
            {
                **entry,
                "length": hi - lo,
                "t_start": float(arrays["time"][lo]),
                "t_end": float(arrays["time"][hi - 1]),
                "images": int(arrays["image_valid"][lo:hi].sum()),
                "modality_samples": {name: int(c) for name, c in zip(EXPERTS, counts)},
                # in a segment: its samples commanding another expert than position
                "non_position_samples": non_position if whole else int((arrays["modality"][lo:hi] != 0).sum()),
                **({"intervention": k, "part_range": [lo, hi]} if s.interventions_only else {}),
            }
        )
    return {
        "names": list(arrays),
        "log": f"{p}: {n} samples, {ep.duration:.2f} s, task {meta.get('task')}, success {ep.success}{tag}",
        "episodes": episodes,
        "segments": segments,
    }


def _read_parts(jobs: list, workers: int):
    """`_read_part` of each job, in job order: in this process, or in `workers` processes
    (each recording is independent; reading the MCAP is most of a build's time)."""
    if workers <= 1 or len(jobs) <= 1:
        yield from map(_read_part, jobs)
        return
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    # spawned, not forked: a fork of a threaded process can inherit a held lock and hang
    pool = ProcessPoolExecutor(max_workers=min(workers, len(jobs)), mp_context=multiprocessing.get_context("spawn"))
    try:
        yield from pool.map(_read_part, jobs)
    finally:
        pool.shutdown(cancel_futures=True)


def _build_into(
    tmp: Path,
    files: list[Path],
    s: SampleSettings,
    estimate: PalmEstimate,
    log: Callable[[str], None],
    workers: int = 1,
) -> None:
    parts = tmp / "parts"
    parts.mkdir()
    stats = DatasetStats()
    episodes: list[dict[str, Any]] = []
    part_of: list[tuple[int, int, int]] = []  # per episode: its recording's parts and its rows there
    skipped: list[dict[str, str]] = []
    total = 0
    jobs = [(i, p, s, parts) for i, p in enumerate(files)]
    for (i, p, _, _), r in zip(jobs, _read_parts(jobs, workers)):
        log(r["log"])
        if "skipped" in r:
            skipped.append({"file": str(p), "reason": r["skipped"]})
            continue
        loaded = {name: np.load(parts / f"{i:06d}.{name}.npy", mmap_mode="r") for name in r["names"]}
        for (lo, hi), entry in zip(r["segments"], r["episodes"]):
            stats.add({name: arr[lo:hi] for name, arr in loaded.items()})
            n = hi - lo
            episodes.append({"index": len(episodes), **entry, "start": total, "end": total + n})
            part_of.append((i, lo, hi))
            total += n
        del loaded
    if total == 0:
        if s.interventions_only:
            raise DatasetError("no samples: none of the recordings holds an operator's correction of a policy")
        raise DatasetError("no samples: none of the recordings holds an operator command")

    shapes: dict[str, tuple[int, ...]] = {}
    for name, (dtype, per, _) in ARRAYS.items():
        per = (s.image_size, s.image_size, 3) if name == "image" else per
        shape = (total,) + tuple(per)
        shapes[name] = shape
        mm = np.lib.format.open_memmap(tmp / f"{name}.npy", mode="w+", dtype=np.dtype(dtype), shape=shape)
        for e, ep_meta in enumerate(episodes):
            if name == "episode_index":  # known without a part of its own
                mm[ep_meta["start"] : ep_meta["end"]] = e
                continue
            i, lo, hi = part_of[e]
            part = parts / f"{i:06d}.{name}.npy"
            mm[ep_meta["start"] : ep_meta["end"]] = np.load(part, mmap_mode="r")[lo:hi]
            if e + 1 == len(episodes) or part_of[e + 1][0] != i:  # the recording's last segment
                part.unlink()
        mm.flush()
        del mm
    shutil.rmtree(parts)

    from hmc_app import __version__

    meta_out = {
        "format": DATASET_FORMAT,
        "schema_version": DATASET_SCHEMA_VERSION,
        "created": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
        "software_version": __version__,
        "rate_hz": s.rate,
        "image_size": s.image_size,
        "chunk_size": s.chunk,
        "position_only": s.position_only,
        "interventions_only": s.interventions_only,
        "recover": s.recover,
        "palm_wrench_solve": estimate.solve,
        "observer_gain": estimate.observer_gain,
        "router_filter": {
            "kind": "first-order low-pass of the modality one-hot, run forward at the control rate",
            "time_constant_s": s.router_tau,
            "update": "g_i = g_{i-1} + (1 - exp(-(t_i - t_{i-1}) / tau)) * (onehot(m_i) - g_{i-1}), g_0 = onehot(m_0)",
        },
        "num_samples": total,
        "num_episodes": len(episodes),
        "experts": list(EXPERTS),
        "whole_body_fields": list(WHOLE_BODY_FIELDS),
        "arrays": {
            name: {"dtype": dtype, "shape": list(shapes[name]), "description": desc}
            for name, (dtype, _, desc) in ARRAYS.items()
        },
        "action_layout": ACTION_LAYOUT.to_json(),
        "proprio_layout": [
            {"name": nm, "offset": sl.start, "size": sl.stop - sl.start, "unit": u, "source": src}
            for (nm, _, u, src), sl in zip(PROPRIO_LAYOUT, proprio_slices().values())
        ],
        "episodes": episodes,
        "skipped": skipped,
        "stats": stats.to_json(),
    }
    with open(tmp / "meta.json.part", "w") as f:
        json.dump(meta_out, f, indent=1)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp / "meta.json.part", tmp / "meta.json")
