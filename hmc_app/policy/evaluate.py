"""N-trial evaluation of policies over seeded task scenes, in parallel worker processes,
with tables shaped like the paper's Table II (success per task) and Table I (seen/unseen,
with the drawer's hand-insertion and pulling stages; the wipe's mean erased fraction beside).

Trial seeds are `seed0 + k` for k < trials, the same for every variant, so all variants
face the same scenes. A variant is a named checkpoint, optionally with its router mode
overridden (`NAME=PATH`, `NAME=PATH:argmax`, `NAME=PATH:position`).

Every trial is a row of `trials.csv` (variant, checkpoint, the SHA-256 of its weights
(first 16 hex digits), router, task, variation, seed, time cap, outcome). With `resume`,
rows already in the output folder's `trials.csv` whose variant, checkpoint, weights, router,
task, variation, seed and time cap all match a planned trial are reused instead of run
again, so an interrupted or extended evaluation continues where it stopped, a checkpoint
retrained in place is evaluated afresh, and the tables always cover every trial asked for.
"""

from __future__ import annotations

import csv
import io
import json
from dataclasses import asdict, dataclass
from pathlib import Path

from hmc_app.errors import ConfigError
from hmc_app.job_runner import Backend, run_jobs
from hmc_app.policy.config import ROUTINGS

__all__ = [
    "Variant",
    "parse_variant",
    "evaluate",
    "read_trials",
    "weights_fingerprint",
    "table_success",
    "table_seen_unseen",
    "write_tables",
]


@dataclass(frozen=True)
class Variant:
    name: str
    checkpoint: str
    router: str | None = None


def parse_variant(text: str) -> Variant:
    """`NAME=PATH[:soft|:argmax]` or a bare PATH (named after its folder)."""
    name, _, rest = text.partition("=") if "=" in text else (Path(text).name, "", text)
    path, _, router = rest.partition(":")
    if router and router not in ROUTINGS:
        raise ConfigError(f"variant {text!r}: router must be one of {', '.join(ROUTINGS)}")
    if not Path(path).is_dir():
        raise ConfigError(f"variant {text!r}: no checkpoint directory {path}")
    return Variant(name or Path(path).name, path, router or None)


_FIELDS = [
    "variant",
    "checkpoint",
    "weights_sha256",
    "router",
    "execute",
    "ensemble",
    "task",
    "variation",
    "seed",
    "max_seconds",
    "success",
    "failure",
    "stages",
    "duration",
    "inference_ms",
    "metrics",
]


def weights_fingerprint(checkpoint: str | Path) -> str:
    """First 16 hex digits of the SHA-256 of a checkpoint's weights file."""
    import hashlib

    f = Path(checkpoint) / "model.safetensors"
    return hashlib.sha256(f.read_bytes()).hexdigest()[:16] if f.is_file() else ""


def _key(
    variant: str, checkpoint: str, weights: str, router, execute, ensemble, task: str, variation: str, seed, max_seconds
) -> tuple:
    cap = "" if max_seconds in (None, "") else f"{float(max_seconds):g}"
    ens = "" if ensemble in (None, "") else f"{float(ensemble):g}"
    return (variant, str(checkpoint), weights, router or "", str(execute or ""), ens, task, variation, int(seed), cap)


def _row_key(r: dict) -> tuple:
    return _key(
        r["variant"],
        r["checkpoint"],
        r["weights_sha256"],
        r["router"],
        r.get("execute"),
        r.get("ensemble"),
        r["task"],
        r["variation"],
        r["seed"],
        r["max_seconds"],
    )


def read_trials(path: str | Path) -> list[dict]:
    """The trials of a `trials.csv` written by `write_tables` (typed back)."""
    rows = []
    with open(path, newline="") as f:
        for r in csv.DictReader(f):
            r.setdefault("weights_sha256", "")  # files from before the column: never reused
            r.setdefault("execute", "")
            r.setdefault("ensemble", "")  # files from before temporal ensembling
            r.setdefault("metrics", "{}")  # files from before the column
            if set(_FIELDS) - set(r):
                raise ConfigError(f"{path}: not a trials file of this hmc_app (columns {', '.join(r)})")
            rows.append(
                {
                    **r,
                    "router": r["router"] or None,
                    "execute": int(r["execute"]) if r["execute"] else None,
                    "ensemble": float(r["ensemble"]) if r["ensemble"] else None,
                    "seed": int(r["seed"]),
                    "max_seconds": float(r["max_seconds"]) if r["max_seconds"] else None,
                    "success": r["success"] == "True",
                    "failure": r["failure"] or None,
                    "stages": json.loads(r["stages"]),
                    "duration": float(r["duration"]),
                    "inference_ms": float(r["inference_ms"]),
                    "metrics": json.loads(r["metrics"] or "{}"),
                }
            )
    return rows


def _trial(args: tuple) -> dict:
    variant, task, variation, seed, max_seconds, execute, ensemble, weights = args
    import torch

    torch.set_num_threads(1)
    from hmc_app.policy.rollout import load_routed, run_rollout

    policy, controller = load_routed(variant.checkpoint, variant.router)
    r = run_rollout(
        policy,
        task,
        variation=variation,
        seed=seed,
        max_seconds=max_seconds,
        execute=execute,
        ensemble=ensemble,
        controller=controller,
    )
    return {
        "variant": variant.name,
        "checkpoint": variant.checkpoint,
        "weights_sha256": weights,
        "router": variant.router,
        "execute": execute,
        "ensemble": ensemble,
        "max_seconds": max_seconds,
        **asdict(r),
    }


def evaluate(
    variants: list[Variant],
    tasks: list[str],
    variations: list[str],
    *,
    trials: int = 15,
    seed0: int = 1000,
    workers: int = 1,
    max_seconds: float | None = None,
    progress: bool = True,
    done: list[dict] | None = None,
    execute: int | None = None,
    ensemble: float | None = None,
    backend: Backend | None = None,
) -> list[dict]:
    """Every variant on every task and variation, `trials` seeds each, on `backend`
    (default: `workers` local processes; see `hmc_app.job_runner`); trials in `done` (rows
    of an earlier `trials.csv`) that match a planned one are reused. `execute` and
    `ensemble` choose how chunks are played (see `hmc_app.policy.rollout.PolicyOperator`)."""
    prints = {v.checkpoint: weights_fingerprint(v.checkpoint) for v in variants}  # hashed once, not per trial
    planned = [
        (v, t, var, seed0 + k, max_seconds, execute, ensemble, prints[v.checkpoint])
        for v in variants
        for t in tasks
        for var in variations
        for k in range(trials)
    ]
    reuse = {_row_key(r): r for r in (done or [])}
    found = {
        i: reuse.get(_key(v.name, v.checkpoint, w, v.router, ex, ens, t, var, seed, cap))
        for i, (v, t, var, seed, cap, ex, ens, w) in enumerate(planned)
    }
    jobs = [job for i, job in enumerate(planned) if found[i] is None]
    results: list[dict] = []
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(jobs), desc="eval", unit="trial")
    try:
        results = run_jobs(
            _trial, jobs, backend or Backend("local", workers), on_result=lambda _: bar.update(1) if bar else None
        )
    finally:
        if bar:
            bar.close()
    fresh = iter(results)
    return [row if row is not None else next(fresh) for row in found.values()]  # found: planned order


def _rate(rows: list[dict], key=lambda r: r["success"]) -> str:
    return f"{100 * sum(bool(key(r)) for r in rows) / len(rows):.0f}" if rows else "-"


def table_success(results: list[dict]) -> list[list[str]]:
    """Table II: success [%] per variant and task, over all variations evaluated."""
    tasks = sorted({r["task"] for r in results})
    rows = [["Method", *[t for t in tasks]]]
    for v in dict.fromkeys(r["variant"] for r in results):
        rows.append([v, *[_rate([r for r in results if r["variant"] == v and r["task"] == t]) for t in tasks]])
    return rows


#: Table I's columns per task: (header, variation, what): what is None (success rate), a
#: stage flag (its rate) or "mean:METRIC" (the mean of a final task metric, x 100).
SEEN_UNSEEN_COLUMNS: dict[str, tuple[tuple[str, str, str | None], ...]] = {
    "lift_bottle": (("Lift Bottle Seen", "seen", None), ("Lift Bottle Unseen", "unseen", None)),
    "open_drawer": (
        ("Drawer Seen Insert", "seen", "hand_inserted"),
        ("Drawer Seen Pull", "seen", "pulled"),
        ("Drawer Unseen Insert", "unseen", "hand_inserted"),
        ("Drawer Unseen Pull", "unseen", "pulled"),
    ),
    "wipe_table": (
        ("Wipe Seen", "seen", None),
        ("Wipe Seen Erased", "seen", "mean:erased_fraction"),
        ("Wipe Unseen", "unseen", None),
        ("Wipe Unseen Erased", "unseen", "mean:erased_fraction"),
    ),
}


def _mean_metric(rows: list[dict], name: str) -> str:
    values = [float(r["metrics"][name]) for r in rows if name in (r.get("metrics") or {})]
    return f"{100 * sum(values) / len(values):.0f}" if values else "-"


def table_seen_unseen(results: list[dict]) -> list[list[str]]:
    """Table I [%]: lift_bottle seen/unseen success, open_drawer seen/unseen hand-insert and
    pull stages and (beyond the paper's table) wipe_table seen/unseen success and mean
    erased fraction of the marks at the end; the columns of the tasks evaluated, in that order (all of them when
    none of these was)."""
    evaluated = {r["task"] for r in results}
    tasks = [t for t in SEEN_UNSEEN_COLUMNS if t in evaluated] or list(SEEN_UNSEEN_COLUMNS)
    columns = [(t, c) for t in tasks for c in SEEN_UNSEEN_COLUMNS[t]]
    rows = [["Method", *[c[0] for _, c in columns]]]
    for v in dict.fromkeys(r["variant"] for r in results):
        row = [v]
        for task, (_, variation, stage) in columns:
            sel = [r for r in results if r["variant"] == v and r["task"] == task and r["variation"] == variation]
            if stage is None:
                row.append(_rate(sel))
            elif stage.startswith("mean:"):
                row.append(_mean_metric(sel, stage[5:]))
            else:
                row.append(_rate(sel, lambda r, s=stage: r["stages"].get(s)))
        rows.append(row)
    return rows


def _markdown(rows: list[list[str]]) -> str:
    out = ["| " + " | ".join(rows[0]) + " |", "|" + "---|" * len(rows[0])]
    out += ["| " + " | ".join(r) + " |" for r in rows[1:]]
    return "\n".join(out)


def write_tables(results: list[dict], out: str | Path, *, keep: list[dict] | None = None) -> dict[str, Path]:
    """Markdown and CSV of both tables plus every trial (trials.csv) into `out`. The tables
    cover `results`; trials.csv also keeps the rows of `keep` (an earlier trials.csv) that
    `results` does not redo, so evaluating a few variants into a folder loses none of the
    trials already there."""
    done = {_row_key(r) for r in results}
    kept = [r for r in (keep or []) if _row_key(r) not in done]
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    paths = {}
    for name, rows in (("table_success", table_success(results)), ("table_seen_unseen", table_seen_unseen(results))):
        (out / f"{name}.md").write_text(_markdown(rows) + "\n")
        buf = io.StringIO()
        csv.writer(buf).writerows(rows)
        (out / f"{name}.csv").write_text(buf.getvalue())
        paths[name] = out / f"{name}.md"
    tmp = out / "trials.csv.tmp"
    with open(tmp, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=_FIELDS)
        w.writeheader()
        for r in [*results, *kept]:
            w.writerow(
                {
                    **r,
                    "router": r["router"] or "",
                    "execute": r.get("execute") or "",
                    "max_seconds": "" if r["max_seconds"] is None else r["max_seconds"],
                    "failure": r["failure"] or "",
                    "stages": json.dumps(r["stages"]),
                    "metrics": json.dumps(r.get("metrics") or {}),
                }
            )
    tmp.replace(out / "trials.csv")
    return paths
