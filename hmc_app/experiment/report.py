"""`hmc experiment report`: the tables and the plot of an experiment, from its trials.

It reads the trials of every evaluation step that has any (a step still running gives the
trials it has written; the report says how complete it is) and writes, into the
experiment's report folder:

* ``report.md``: the data made, the main table (per variant and variation: success and the
  task's stage rates, mean and spread over training seeds), HMC's paired differences
  against every other row with 95 % bootstrap intervals (`statistics`), the sweep of the
  multi-expert count, the paper's numbers for the task beside, and what the numbers show;
* ``main.csv``, ``differences.csv``, ``sweep.csv``; ``sweep.png`` (success against the
  multi-expert demonstrations, seen and unseen); ``trials.csv``: every trial, with its
  variant, data size and training seed.

With `docs`, the Markdown also replaces the experiment's section of that file (between
``<!-- experiment NAME -->`` and ``<!-- /experiment NAME -->``; appended when absent).
"""

from __future__ import annotations

import csv
import io
import json
import os
from dataclasses import dataclass
from pathlib import Path

from hmc_app.experiment.experiment_config import ExperimentConfig
from hmc_app.experiment.paper_results import paper_rows
from hmc_app.experiment.statistics import Difference, Outcomes, Spread, paired_difference, spread
from hmc_app.experiment.steps import Step, main_size, plan_steps
from hmc_app.experiment.variants import TRAININGS, VARIANTS

__all__ = ["Measure", "measures_of", "collect", "report_experiment"]


@dataclass(frozen=True)
class Measure:
    """header; what: None (success), a stage flag, or "mean:METRIC" (a final task metric)."""

    header: str
    what: str | None

    def value(self, row: dict) -> float:
        if self.what is None:
            return float(bool(row["success"]))
        if self.what.startswith("mean:"):
            return float((row.get("metrics") or {}).get(self.what[5:], float("nan")))
        return float(bool(row["stages"].get(self.what)))


def measures_of(task: str) -> list[Measure]:
    """Success, then the task's stage rates and metrics of Table I."""
    from hmc_app.policy.evaluate import SEEN_UNSEEN_COLUMNS

    out = [Measure("success", None)]
    names = {"hand_inserted": "insert", "pulled": "pull", "mean:erased_fraction": "erased"}
    for _, _, what in SEEN_UNSEEN_COLUMNS.get(task, ()):
        if what is not None and all(m.what != what for m in out):
            out.append(Measure(names.get(what, what), what))
    return out


#: (variant, data size, variation, measure header) -> outcomes by training and trial seed.
Table = dict[tuple[str, int | None, str, str], Outcomes]


def collect(config: ExperimentConfig, steps: list[Step]) -> tuple[Table, list[dict], int]:
    """The outcomes of every evaluation step's trials so far, the trials themselves (with
    variant, size and training seed), and how many evaluation steps are complete."""
    from hmc_app.policy.evaluate import read_trials

    table: Table = {}
    trials: list[dict] = []
    complete = 0
    measures = measures_of(config.task)
    for step in steps:
        if step.kind != "eval":
            continue
        complete += step.done
        path = step.folder / "trials.csv"
        if not path.is_file():
            continue
        v, size, seed = step.info["variant"], step.info["size"], step.info["seed"]
        for row in read_trials(path):
            trials.append({"size": "" if size is None else size, "training_seed": seed, **row})
            for m in measures:
                key = (v, size, row["variation"], m.header)
                table.setdefault(key, {}).setdefault(seed, {})[row["seed"]] = m.value(row)
    return table, trials, complete


def _pct(s: Spread | None) -> str:
    if s is None:
        return "-"
    seeds = "/".join(f"{100 * r:.0f}" for r in s.per_seed)
    return f"{100 * s.mean:.0f} ± {100 * s.sd:.0f} ({seeds})"


def _diff(d: Difference | None) -> str:
    if d is None:
        return "-"
    return f"{100 * d.mean:+.0f} [{100 * d.low:+.0f}, {100 * d.high:+.0f}]" + (" *" if d.separates else "")


def _markdown(rows: list[list[str]]) -> str:
    out = ["| " + " | ".join(rows[0]) + " |", "|" + "---|" * len(rows[0])]
    return "\n".join(out + ["| " + " | ".join(r) + " |" for r in rows[1:]])


def _csv(rows: list[list]) -> str:
    buf = io.StringIO()
    csv.writer(buf).writerows(rows)
    return buf.getvalue()


def _size_of(config: ExperimentConfig, variant: str) -> int | None:
    return main_size(config, TRAININGS[VARIANTS[variant].training].data)


def _data_section(config: ExperimentConfig, steps: list[Step]) -> list[str]:
    lines = ["| Step | Episodes | Successful | Folder |", "|---|---|---|---|"]
    for s in steps:
        if s.kind == "demos":
            done = json.loads((s.folder / "done.json").read_text()) if s.done else None
            n = f"{done['episodes']}" if done else "not made"
            ok = f"{done['successes']}" if done else "-"
            lines.append(f"| {s.name} | {n} | {ok} | `{s.folder.name}` |")
        elif s.kind == "dataset":
            done = json.loads((s.folder / "done.json").read_text()) if s.done else None
            n = f"{len(done['episodes'])}" if done else "not made"
            lines.append(f"| {s.name} | {n} | - | `{s.folder.name}` |")
    return lines


def _plot(config: ExperimentConfig, table: Table, sweep_rows: list[list], path: Path) -> bool:
    if not config.sweep:
        return False
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    variations = list(config.evaluation.variations)
    have = [
        v
        for v in config.sweep
        for size in config.data[TRAININGS[VARIANTS[v].training].data].sizes
        for var in variations
        if spread(table.get((v, size, var, "success"), {})) is not None
    ]
    if not have:  # no trial yet: no empty figure
        path.unlink(missing_ok=True)
        return False
    fig, axes = plt.subplots(1, len(variations), figsize=(4.2 * len(variations), 3.4), sharey=True, squeeze=False)
    for ax, variation in zip(axes[0], variations, strict=True):
        for variant in config.sweep:
            role = TRAININGS[VARIANTS[variant].training].data
            xs, ys, es = [], [], []
            for size in config.data[role].sizes:
                s = spread(table.get((variant, size, variation, "success"), {}))
                if s is not None and size is not None:
                    xs.append(size)
                    ys.append(100 * s.mean)
                    es.append(100 * s.sd)
            if xs:
                ax.errorbar(xs, ys, yerr=es, marker="o", capsize=3, label=VARIANTS[variant].label)
        ax.set_title(f"{config.task}, {variation}")
        ax.set_xlabel("multi-expert demonstrations")
        ax.set_ylim(-5, 105)
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("success [%] (mean ± sd over training seeds)")
    axes[0][0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return True


def _findings(config: ExperimentConfig, table: Table, diffs: dict) -> list[str]:
    """What the main table shows, stated from the numbers (no ordering is assumed)."""
    out = []
    for variation in config.evaluation.variations:
        means = {}
        for v in config.variants:
            s = spread(table.get((v, _size_of(config, v), variation, "success"), {}))
            if s is not None:
                means[v] = s.mean
        if not means:
            continue
        top = max(means.values())
        best = [v for v, m in means.items() if m == top]
        line = f"- {variation}: the highest mean success is {100 * top:.0f} % ({', '.join(best)})"
        if "hmc" in means:
            sep = [v for v, d in diffs.get(variation, {}).items() if d is not None and d.separates]
            above = [v for v in sep if diffs[variation][v].mean > 0]
            below = [v for v in sep if diffs[variation][v].mean < 0]
            line += f"; HMC {100 * means['hmc']:.0f} %. "
            line += f"HMC is above {', '.join(above) or 'no row'} and below {', '.join(below) or 'no row'} "
            line += "with 95 % intervals that exclude zero; every other difference is within chance."
        out.append(line)
    return out


def report_experiment(config: ExperimentConfig, *, docs: str | Path | None = None) -> Path:
    """Write the report (see the module docstring); returns the path of report.md."""
    steps = plan_steps(config)
    table, trials, complete = collect(config, steps)
    n_eval = sum(s.kind == "eval" for s in steps)
    measures = measures_of(config.task)
    variations = list(config.evaluation.variations)
    out = Path(config.report)
    out.mkdir(parents=True, exist_ok=True)

    header = ["Method", "Variant"] + [f"{var} {m.header}" for var in variations for m in measures]
    main = [header]
    for v in config.variants:
        size = _size_of(config, v)
        cells = [_pct(spread(table.get((v, size, var, m.header), {}))) for var in variations for m in measures]
        main.append([VARIANTS[v].label, v, *cells])

    diffs: dict[str, dict[str, Difference | None]] = {}
    diff_rows = [["HMC minus", *[f"{var} success" for var in variations]]]
    if "hmc" in config.variants:
        hmc_size = _size_of(config, "hmc")
        for v in config.variants:
            if v == "hmc":
                continue
            cells = []
            for var in variations:
                d = paired_difference(
                    table.get(("hmc", hmc_size, var, "success"), {}),
                    table.get((v, _size_of(config, v), var, "success"), {}),
                )
                diffs.setdefault(var, {})[v] = d
                cells.append(_diff(d))
            diff_rows.append([f"{VARIANTS[v].label} ({v})", *cells])

    sweep_rows = [["Variant", "Demonstrations", *[f"{var} success" for var in variations]]]
    for v in config.sweep:
        role = TRAININGS[VARIANTS[v].training].data
        for size in config.data[role].sizes:
            cells = [_pct(spread(table.get((v, size, var, "success"), {}))) for var in variations]
            sweep_rows.append([v, "all" if size is None else str(size), *cells])

    (out / "main.csv").write_text(_csv(main))
    (out / "differences.csv").write_text(_csv(diff_rows))
    (out / "sweep.csv").write_text(_csv(sweep_rows))
    plotted = _plot(config, table, sweep_rows, out / "sweep.png")
    _write_trials(trials, out / "trials.csv")

    r = config.recipe
    e = config.evaluation
    lines = [
        f"### Experiment {config.name}: {config.task}",
        "",
        f"Made by `hmc experiment run {config.file or config.name}` and `hmc experiment report "
        f"{config.file or config.name}`. "
        f"{complete} of {n_eval} evaluation steps complete ({len(trials)} trials so far). "
        f"Recipe: {r.size} model, {r.steps} steps ({r.pretrain_steps or r.steps} pretraining), batch {r.batch_size}, "
        f"lr {r.lr:g} ({r.lr_schedule}), router KL weight {r.lambda_router:g}, {r.normalization} normalisation, "
        f"checkpoint: {r.checkpoint} on up to {r.val_samples} held-out samples spread over every held-out episode, "
        f"training seeds {', '.join(map(str, r.seeds))}. Evaluation: {e.trials} trials per training seed and "
        f"variation, seeds {e.seed0}..{e.seed0 + e.trials - 1}, the same for every variant.",
        "",
        "#### Data",
        "",
        *_data_section(config, steps),
        "",
        "#### Success and stages [%]: mean ± sd over training seeds (per seed)",
        "",
        _markdown(main),
        "",
    ]
    if len(diff_rows) > 1:
        lines += [
            "#### HMC against each row: paired difference [percentage points] and 95 % bootstrap interval",
            "",
            "Paired on training seed and trial seed; * marks an interval that excludes zero.",
            "",
            _markdown(diff_rows),
            "",
        ]
    if len(sweep_rows) > 1:
        lines += ["#### Success against the multi-expert demonstrations [%]", "", _markdown(sweep_rows), ""]
        if plotted:
            lines += ["![success against demonstrations](sweep.png)", ""]
    paper = paper_rows(config.task)
    if paper:
        lines += ["#### The paper's numbers for this task (real G1) [%]", "", _markdown(paper), ""]
    findings = _findings(config, table, diffs)
    if findings:
        lines += ["#### What the numbers show", "", *findings, ""]
    text = "\n".join(lines)
    (out / "report.md").write_text(text)
    if docs is not None:
        docs = Path(docs)
        # the plot's link, relative to the Markdown file it is spliced into
        plot = Path(os.path.relpath((out / "sweep.png").resolve(), docs.resolve().parent)).as_posix()
        _splice(docs, config.name, text.replace("](sweep.png)", f"]({plot})"))
    return out / "report.md"


def _write_trials(trials: list[dict], path: Path) -> None:
    fields = ["variant", "size", "training_seed", "variation", "seed", "success", "failure", "stages", "metrics"]
    fields += ["duration", "router", "checkpoint", "weights_sha256"]
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=fields, extrasaction="ignore")
    w.writeheader()
    for t in trials:
        w.writerow({**t, "stages": json.dumps(t["stages"]), "metrics": json.dumps(t.get("metrics") or {})})
    path.write_text(buf.getvalue())


def _splice(path: Path, name: str, text: str) -> None:
    begin, end = f"<!-- experiment {name} -->", f"<!-- /experiment {name} -->"
    body = path.read_text() if path.is_file() else ""
    block = f"{begin}\n{text}\n{end}"
    if begin in body and end in body:
        head, rest = body.split(begin, 1)
        body = head + block + rest.split(end, 1)[1]
    else:
        body = body.rstrip("\n") + "\n\n" + block + "\n"
    path.write_text(body)
