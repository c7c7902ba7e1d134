"""Experiments: one declarative file from data to tables (`hmc experiment run FILE`,
`hmc experiment report FILE`).

The file (`experiment_config`) names the demonstrations to generate, the shared training
recipe, the variants (the paper's rows, `variants`) and the evaluation; `steps` plans
them as content-keyed steps, `runner` makes those not made yet, and `report` writes the
tables, the paired differences (`statistics`) and the plot.
"""

from hmc_app.experiment.experiment_config import (
    DataConfig,
    EvaluationConfig,
    ExperimentConfig,
    Recipe,
    load_experiment,
)
from hmc_app.experiment.report import report_experiment
from hmc_app.experiment.runner import ExperimentFailed, run_experiment
from hmc_app.experiment.steps import Step, plan_steps
from hmc_app.experiment.variants import TRAININGS, VARIANTS

__all__ = [
    "DataConfig",
    "EvaluationConfig",
    "ExperimentConfig",
    "Recipe",
    "load_experiment",
    "run_experiment",
    "report_experiment",
    "ExperimentFailed",
    "Step",
    "plan_steps",
    "TRAININGS",
    "VARIANTS",
]
