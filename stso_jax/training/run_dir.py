"""The files of a run directory and the refusal to overwrite one.

DIR/config.json      RunConfig (problem name and config, TrainConfig): reproduces the run
DIR/metrics.csv      one row per iteration (columns: :func:`metric_columns`)
DIR/checkpoints/     orbax checkpoints, the latest few and the best (stso_jax.checkpoint)
DIR/evaluation.npz   held-out evaluation data (stso_jax.evaluation.Evaluation)
DIR/summary.json     evaluation summary and run facts
DIR/figures/*.png    stso plot
"""

from __future__ import annotations

import csv
import json
import math
import pathlib
import shutil

CONFIG = "config.json"
METRICS = "metrics.csv"
CHECKPOINTS = "checkpoints"
EVALUATION = "evaluation.npz"
SUMMARY = "summary.json"
FIGURES = "figures"
RUN_ENTRIES = (CONFIG, METRICS, CHECKPOINTS, EVALUATION, SUMMARY, FIGURES)

LEADING_COLUMNS = (
    "iteration",
    "loss",
    "state_cost_mean",
    "state_cost_std",
    "control_effort",
    "ess",
    "seconds",
)


class RunExistsError(ValueError):
    """The output directory already holds a run and neither resume nor force was asked for."""


def metric_columns(
    scalar_metrics, n_actuators: int, ndim: int, validation: bool = False
) -> list[str]:
    """Column order of ``metrics.csv``.

    ``iteration`` (0-based; the row describes the design *before* update ``iteration`` and the
    update's metrics), ``loss``, ``state_cost_mean``, ``state_cost_std``, ``control_effort``,
    ``ess``, ``seconds`` (wall-clock seconds of training so far, compilation included, summed
    over resumed sessions), then the update's other scalar metrics in alphabetical order,
    ``validation_state_cost_mean`` / ``_std`` when periodic evaluation is on (empty on rows
    without one), and the actuators: ``position_i`` (``position_i_x``, ``position_i_y`` in 2D)
    and ``width_i``.
    """
    others = sorted(set(scalar_metrics) - set(LEADING_COLUMNS))
    columns = [*LEADING_COLUMNS, *others]
    if validation:
        columns += ["validation_state_cost_mean", "validation_state_cost_std"]
    for i in range(n_actuators):
        if ndim == 1:
            columns.append(f"position_{i}")
        else:
            columns += [f"position_{i}_{'xyz'[axis]}" for axis in range(ndim)]
    columns += [f"width_{i}" for i in range(n_actuators)]
    return columns


class RunDirectory:
    """Paths and files of a run directory ``path``."""

    def __init__(self, path):
        self.path = pathlib.Path(path)

    config = property(lambda self: self.path / CONFIG)
    metrics = property(lambda self: self.path / METRICS)
    checkpoints = property(lambda self: self.path / CHECKPOINTS)
    evaluation = property(lambda self: self.path / EVALUATION)
    summary = property(lambda self: self.path / SUMMARY)
    figures = property(lambda self: self.path / FIGURES)

    def holds_run(self) -> bool:
        return any((self.path / entry).exists() for entry in RUN_ENTRIES)

    def prepare(self, *, resume: bool = False, force: bool = False) -> None:
        """Make the directory ready: refuse to overwrite a run unless ``force`` (which deletes
        the run's files, nothing else), and for ``resume`` require a checkpoint."""
        if resume and force:
            raise ValueError("--resume and --force exclude each other")
        if resume:
            if not self.checkpoints.is_dir() or not any(self.checkpoints.iterdir()):
                raise ValueError(f"cannot resume: {self.checkpoints} holds no checkpoint")
            return
        if self.holds_run():
            if not force:
                raise RunExistsError(
                    f"{self.path} already holds a run; pass --resume {self.path} to continue "
                    "it, --force to overwrite it, or choose another --out"
                )
            for entry in RUN_ENTRIES:
                target = self.path / entry
                if target.is_dir():
                    shutil.rmtree(target)
                elif target.exists():
                    target.unlink()
        self.path.mkdir(parents=True, exist_ok=True)

    def write_metrics(self, columns: list[str], history: dict) -> None:
        """Rewrite ``metrics.csv`` with every row of ``history`` (column -> list)."""
        with open(self.metrics, "w", newline="") as f:
            writer = csv.writer(f)
            writer.writerow(columns)
            n_rows = len(history.get(columns[0], []))
            for i in range(n_rows):
                writer.writerow([_cell(history[c][i]) for c in columns])

    def append_metrics(self, columns: list[str], row: dict) -> None:
        with open(self.metrics, "a", newline="") as f:
            csv.writer(f).writerow([_cell(row[c]) for c in columns])

    def read_metrics(self) -> dict:
        """Columns of ``metrics.csv`` as lists of floats (empty cells become NaN)."""
        with open(self.metrics, newline="") as f:
            rows = list(csv.reader(f))
        if not rows:
            raise ValueError(f"{self.metrics} is empty")
        header, body = rows[0], rows[1:]
        return {
            name: [float(r[j]) if r[j] != "" else math.nan for r in body]
            for j, name in enumerate(header)
        }

    def write_summary(self, summary: dict) -> None:
        self.summary.write_text(json.dumps(summary, indent=2) + "\n")

    def read_summary(self) -> dict:
        return json.loads(self.summary.read_text()) if self.summary.exists() else {}


def _cell(value) -> str:
    if value is None:
        return ""
    if isinstance(value, float):
        return repr(value)
    return str(value)
