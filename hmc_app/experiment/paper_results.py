"""The paper's Table I and Table II (real Unitree G1, 15 trials per cell), for printing
beside an experiment's own numbers. Values in percent; None where the paper gives no
number for that row."""

from __future__ import annotations

__all__ = ["TABLE_II", "TABLE_I", "paper_rows"]

#: Table II: success [%] per task.
TABLE_II: dict[str, dict[str, int]] = {
    "Stiff Policy": {"wipe_table": 33, "lift_bottle": 67, "open_drawer": 80},
    "ACT (vanilla)": {"wipe_table": 33, "lift_bottle": 60, "open_drawer": 40},
    "ACT (meta)": {"wipe_table": 47, "lift_bottle": 67, "open_drawer": 47},
    "HMC (w/o soft routing)": {"wipe_table": 87, "lift_bottle": 93, "open_drawer": 80},
    "HMC (ours)": {"wipe_table": 93, "lift_bottle": 93, "open_drawer": 87},
}

#: Table I, the ablations: lift_bottle (seen, unseen success) and open_drawer (seen
#: insert, seen pull, unseen insert, unseen pull).
TABLE_I: dict[str, dict[str, tuple[int, ...]]] = {
    "Stiff Policy": {"lift_bottle": (67, 33), "open_drawer": (80, 80, 33, 20)},
    "Compliant Policy": {"lift_bottle": (80, 40), "open_drawer": (80, 53, 67, 13)},
    "HMC (w/o soft routing)": {"lift_bottle": (93, 53), "open_drawer": (80, 80, 53, 47)},
    "HMC (from scratch)": {"lift_bottle": (87, 60), "open_drawer": (60, 60, 47, 33)},
    "HMC (ours)": {"lift_bottle": (93, 80), "open_drawer": (87, 87, 67, 67)},
}

_TABLE_I_COLUMNS = {
    "lift_bottle": ("seen success", "unseen success"),
    "open_drawer": ("seen insert", "seen pull", "unseen insert", "unseen pull"),
}


def paper_rows(task: str) -> list[list[str]]:
    """A table of the paper's numbers for `task`: each method's Table II success and,
    where Table I covers the task, its seen/unseen columns (empty when none)."""
    extra = _TABLE_I_COLUMNS.get(task, ())
    rows = [["Method (paper)", "Table II success", *[f"Table I {c}" for c in extra]]]
    for label in dict.fromkeys([*TABLE_II, *TABLE_I]):
        ii = TABLE_II.get(label, {}).get(task)
        i = TABLE_I.get(label, {}).get(task, ())
        if ii is None and not i:
            continue
        cells = [str(x) for x in i] if i else ["-"] * len(extra)
        rows.append([label, "-" if ii is None else str(ii), *cells])
    return rows if len(rows) > 1 else []
