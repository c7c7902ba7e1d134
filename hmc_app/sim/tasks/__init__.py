"""The three task scenes of the paper's experiments, by name."""

from __future__ import annotations

import importlib

from hmc_app.errors import UnknownNameError
from hmc_app.sim.tasks.task import VARIATIONS, Task, TaskContext, TaskStatus
from hmc_app.vocabulary import TaskName

__all__ = ["TASKS", "VARIATIONS", "Task", "TaskContext", "TaskStatus", "make_task", "task_class"]

#: Task name -> "module:Class" (imported on first use).
TASKS: dict[TaskName, str] = {
    "wipe_table": "hmc_app.sim.tasks.wipe_table:WipeTable",
    "lift_bottle": "hmc_app.sim.tasks.lift_bottle:LiftBottle",
    "open_drawer": "hmc_app.sim.tasks.open_drawer:OpenDrawer",
}


def task_class(name: str) -> type[Task]:
    if name not in TASKS:
        raise UnknownNameError(f"unknown task {name!r}; valid: {', '.join(TASKS)}")
    module, cls = TASKS[name].split(":")
    return getattr(importlib.import_module(module), cls)


def make_task(name: str, *, variation: str = "seen", seed: int = 0) -> Task:
    """Build a task by name; unknown names raise `UnknownNameError` listing the valid ones."""
    return task_class(name)(variation=variation, seed=seed)
