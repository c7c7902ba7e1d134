"""The phase-by-expert matrix and the premise table: scripted success, measured per cell.

Two experiments on the scripted experts, each a set of cells of seeded episodes:

* the **phase-by-expert matrix** (`matrix_cells`): for each task and each phase of its
  phase table (`ScriptedExpert.PHASES`), the multi-expert script with that one phase run
  by each of the four experts (`EXPERTS`), the other phases as the table says. The cell of
  the table's own expert is the multi-expert script itself;
* the **premise table** (`premise_cells`): each task's position-only, multi-expert and
  compliant-only scripts (`KINDS`).

Each cell runs `episodes` episodes (seeds `seed` ... `seed + episodes - 1`) per variation.
Per cell the tables give the successes, and for the matrix the phase's mean duration [s]
(time from entering the phase to the next phase change, or to the episode's end) and its
mean tracking error [cm] (commanded minus measured palm position, both hands), over the
episodes that entered the phase.

Episodes are stored one JSON line each in ``episodes.jsonl`` under the output folder, keyed
by the cell, the seed and `code_key` (a hash of the source of the scripts, the tasks, the
simulator and the controller): a rerun runs only the episodes missing for the current code
(resume), and results of other code are never mixed in. The tables are written as
``<name>.md`` and ``<name>.csv``.
"""

from __future__ import annotations

import csv
import io
import json
import os
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path

from hmc_app.code_key import code_key as shared_code_key
from hmc_app.control import EXPERTS
from hmc_app.demos.demos import EpisodeResult, check_episode_names, expert_class, run_episode
from hmc_app.errors import ConfigError, HmcError
from hmc_app.job_runner import Backend, run_jobs
from hmc_app.sim.tasks import TASKS

__all__ = [
    "Cell",
    "CellStats",
    "matrix_cells",
    "premise_cells",
    "code_key",
    "run_cells",
    "cell_stats",
    "matrix_tables",
    "premise_tables",
    "write_tables",
    "known_tasks",
]

#: The source folders whose code decides an episode's outcome (for `code_key`), and the
#: modules there that do not (the command lines and this file).
_SOURCES = ("demos", "sim", "sim/tasks", "control", "robot")
_NOT_EPISODE_CODE = frozenset({"demos/cli.py", "demos/phase_matrix.py"})
_EPISODES = "episodes.jsonl"


@dataclass(frozen=True)
class Cell:
    """One cell: a task, a variation, a kind and the phases run by another expert."""

    task: str
    variation: str
    kind: str
    phase_experts: tuple[tuple[str, str], ...] = ()

    @property
    def key(self) -> str:
        """A stable text key, e.g. ``"open_drawer/unseen/multi/pull=position"``."""
        swaps = ",".join(f"{p}={e}" for p, e in self.phase_experts) or "-"
        return f"{self.task}/{self.variation}/{self.kind}/{swaps}"


def matrix_cells(tasks: Iterable[str], variations: Iterable[str], phases: Iterable[str] | None = None) -> list[Cell]:
    """Every (phase, expert) cell of each task, per variation; a phase's own expert is
    the plain multi-expert cell (listed once per task and variation). phases: only these
    phases are swapped (None: all; names no task has are an error)."""
    tasks = list(tasks)
    wanted = None if phases is None else set(phases)
    if wanted is not None:
        known = {p for t in tasks for p in expert_class(t).phase_table()}
        unknown = sorted(wanted - known)
        if unknown:
            raise ConfigError(f"no task has phase {', '.join(unknown)}; phases: {', '.join(sorted(known))}")
    out: list[Cell] = []
    for task in tasks:
        table = expert_class(task).phase_table()
        for variation in variations:
            check_episode_names(task, "multi", variation)
            out.append(Cell(task, variation, "multi"))
            for phase, row in table.items():
                if wanted is None or phase in wanted:
                    out += [Cell(task, variation, "multi", ((phase, e),)) for e in EXPERTS if e != row.expert]
    return out


def premise_cells(tasks: Iterable[str], variations: Iterable[str]) -> list[Cell]:
    """The three kinds of each task, per variation."""
    out = []
    for task in tasks:
        for variation in variations:
            for kind in ("position", "multi", "compliant"):
                check_episode_names(task, kind, variation)
                out.append(Cell(task, variation, kind))
    return out


def code_key() -> str:
    """A short hash of the code that decides an episode (scripts, tasks, simulator,
    controller, robot model; see `hmc_app.code_key`)."""
    return shared_code_key(_SOURCES, _NOT_EPISODE_CODE)


def _worker(args: tuple) -> dict:
    cell, seed = args
    try:
        r = run_episode(cell.task, cell.kind, cell.variation, seed, phase_experts=dict(cell.phase_experts) or None)
    except HmcError as exc:  # a failed episode is a result, not a crash of the whole batch
        r = EpisodeResult(cell.task, cell.kind, cell.variation, int(seed), False, f"error: {exc}", {}, 0.0, 0.0)
    return _row(cell, r)


def _row(cell: Cell, r: EpisodeResult) -> dict:
    return {
        "cell": cell.key,
        "seed": r.seed,
        "success": r.success,
        "failure": r.failure,
        "duration": round(r.duration, 4),
        "wall": round(r.wall, 3),
        "phase_time": {k: round(v, 4) for k, v in r.phase_durations().items()},
        "phase_tracking": {k: round(v, 6) for k, v in r.phase_tracking.items()},
        "causes": [[c.phase, c.cause] for c in r.transitions],
    }


def _load(path: Path, key: str) -> dict[tuple[str, int], dict]:
    done: dict[tuple[str, int], dict] = {}
    if not path.exists():
        return done
    for line in path.read_text().splitlines():
        try:
            row = json.loads(line)
        except json.JSONDecodeError:  # a line cut short by a crash: that episode runs again
            continue
        if row.get("code") == key:
            done[(row["cell"], int(row["seed"]))] = row
    return done


def run_cells(
    cells: list[Cell],
    episodes: int,
    out: str | Path,
    *,
    seed: int = 0,
    backend: Backend | None = None,
    on_result: Callable[[dict], object] | None = None,
) -> dict[tuple[str, int], dict]:
    """Run the episodes of `cells` not yet stored in `out`/episodes.jsonl for the current
    code, append each as it finishes, and return every stored row of these cells by
    (cell key, seed)."""
    if episodes < 1:
        raise ConfigError(f"episodes must be at least 1, got {episodes}")
    if seed < 0:
        raise ConfigError(f"seed must be non-negative, got {seed}")
    folder = Path(out)
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / _EPISODES
    key = code_key()
    done = _load(path, key)
    seeds = range(seed, seed + episodes)
    jobs = [(c, s) for c in cells for s in seeds if (c.key, s) not in done]
    with path.open("a+") as f:
        f.seek(0, os.SEEK_END)
        if f.tell() > 0:  # a last line cut short by a crash is closed, so the next row starts fresh
            f.seek(f.tell() - 1)
            if f.read(1) != "\n":
                f.write("\n")

        def keep(row: dict) -> None:
            row = {"code": key, **row}
            f.write(json.dumps(row) + "\n")
            f.flush()
            os.fsync(f.fileno())
            done[(row["cell"], int(row["seed"]))] = row
            if on_result is not None:
                on_result(row)

        if jobs:
            run_jobs(_worker, jobs, backend or Backend("local", 1), on_result=keep)
    wanted = {c.key for c in cells}
    return {k: v for k, v in done.items() if k[0] in wanted and k[1] in seeds}


@dataclass(frozen=True)
class CellStats:
    """A cell's outcome: successes of n episodes; per phase, the mean time [s] and tracking
    error [m] over the episodes that entered it; failure reasons counted."""

    successes: int
    n: int
    phase_time: dict[str, float] = field(default_factory=dict)
    phase_tracking: dict[str, float] = field(default_factory=dict)
    failures: dict[str, int] = field(default_factory=dict)


def cell_stats(rows: dict[tuple[str, int], dict], cell: Cell) -> CellStats:
    """The stats of `cell` from `run_cells`' rows."""
    mine = [r for (k, _), r in rows.items() if k == cell.key]
    times: dict[str, list[float]] = {}
    tracks: dict[str, list[float]] = {}
    failures: dict[str, int] = {}
    for r in mine:
        for k, v in r["phase_time"].items():
            times.setdefault(k, []).append(v)
        for k, v in r["phase_tracking"].items():
            tracks.setdefault(k, []).append(v)
        if not r["success"]:
            reason = (r["failure"] or "?").split(":")[0]
            failures[reason] = failures.get(reason, 0) + 1
    return CellStats(
        sum(bool(r["success"]) for r in mine),
        len(mine),
        {k: sum(v) / len(v) for k, v in times.items()},
        {k: sum(v) / len(v) for k, v in tracks.items()},
        failures,
    )


def _failures(st: CellStats) -> str:
    return ", ".join(f"{k} x{v}" for k, v in sorted(st.failures.items(), key=lambda kv: -kv[1])) or "-"


def _csv(header: list[str], rows: list[list]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(header)
    w.writerows(rows)
    return buf.getvalue()


def matrix_tables(
    rows: dict[tuple[str, int], dict], tasks: list[str], variations: list[str], phases: Iterable[str] | None = None
) -> tuple[str, str]:
    """The matrix as (Markdown, CSV). Markdown: per task, one row per phase, one column per
    expert; a cell reads ``seen s/n, unseen s/n`` then the phase's time [s] and tracking
    error [cm] (averaged over the variations); the table's own expert is marked *."""
    md: list[str] = []
    out: list[list] = []
    for task in tasks:
        table = expert_class(task).phase_table()
        md += [f"### {task}", "", "| phase | " + " | ".join(EXPERTS) + " |", "|---" * (len(EXPERTS) + 1) + "|"]
        for phase, row in table.items():
            if phases is not None and phase not in set(phases):
                continue
            cells_md = []
            for e in EXPERTS:
                swaps = () if e == row.expert else ((phase, e),)
                parts, times, tracks = [], [], []
                for v in variations:
                    st = cell_stats(rows, Cell(task, v, "multi", swaps))
                    parts.append(f"{st.successes}/{st.n}")
                    if phase in st.phase_time:
                        times.append(st.phase_time[phase])
                    if phase in st.phase_tracking:
                        tracks.append(st.phase_tracking[phase])
                    out.append(
                        [
                            task,
                            phase,
                            e,
                            int(e == row.expert),
                            v,
                            st.successes,
                            st.n,
                            _fmt(st.phase_time.get(phase)),
                            _fmt(None if phase not in st.phase_tracking else 100 * st.phase_tracking[phase]),
                            _failures(st),
                        ]
                    )
                t = f"{sum(times) / len(times):.1f} s" if times else "-"
                c = f"{100 * sum(tracks) / len(tracks):.1f} cm" if tracks else "-"
                mark = " *" if e == row.expert else ""
                cells_md.append(f"{', '.join(parts)}{mark}<br>{t}, {c}")
            md.append(f"| {phase} | " + " | ".join(cells_md) + " |")
        md.append("")
    header = ["task", "phase", "expert", "table_expert", "variation", "successes", "n", "phase_time_s"]
    header += ["tracking_cm", "failures"]
    return "\n".join(md), _csv(header, out)


def premise_tables(rows: dict[tuple[str, int], dict], tasks: list[str], variations: list[str]) -> tuple[str, str]:
    """The premise table as (Markdown, CSV): per task and variation, each kind's successes
    and its failure reasons."""
    kinds = ("position", "multi", "compliant")
    md = ["| task | variation | position-only | multi-expert | compliant-only |", "|---|---|---|---|---|"]
    out: list[list] = []
    for task in tasks:
        for v in variations:
            parts = []
            for k in kinds:
                st = cell_stats(rows, Cell(task, v, k))
                pct = f" ({100 * st.successes / st.n:.0f} %)" if st.n else ""
                parts.append(f"{st.successes}/{st.n}{pct}")
                out.append([task, v, k, st.successes, st.n, _failures(st)])
            md.append(f"| {task} | {v} | " + " | ".join(parts) + " |")
    md.append("")
    md.append("Failures (kind: reason x count):")
    md.append("")
    for task, v, k, _s, _n, fails in out:
        if fails != "-":
            md.append(f"- {task} {v} {k}: {fails}")
    return "\n".join(md) + "\n", _csv(["task", "variation", "kind", "successes", "n", "failures"], out)


def _fmt(x: float | None) -> str:
    return "" if x is None else f"{x:.3f}"


def write_tables(out: str | Path, name: str, markdown: str, table_csv: str) -> tuple[Path, Path]:
    """Write ``<name>.md`` and ``<name>.csv`` into `out`, each whole or not at all (a
    temporary file renamed into place)."""
    paths = []
    for ext, text in (("md", markdown), ("csv", table_csv)):
        path = Path(out) / f"{name}.{ext}"
        tmp = path.with_suffix(path.suffix + ".tmp")
        tmp.write_text(text)
        tmp.replace(path)
        paths.append(path)
    return paths[0], paths[1]


def known_tasks(names: Iterable[str]) -> list[str]:
    """`names` checked against the task registry (in the given order)."""
    out = list(names)
    for t in out:
        if t not in TASKS:
            raise ConfigError(f"unknown task {t!r}; valid: {', '.join(TASKS)}")
    return out
