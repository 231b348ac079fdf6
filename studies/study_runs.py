"""A study's training runs: ``stso train NAME --seed S`` with overrides into a run directory,
trained once and reused while its recorded config is the one asked for.

A run counts as current when its ``config.json`` records, field for field, the problem config
and the training config that ``RunConfig.default(name)`` with the overrides gives now: a run
from before a config field existed is retrained, though it would load with the field's current
default.
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path

import stso_jax as stso

FINISHED = ("completed", "non_finite")


def is_current(out: Path, name: str, seed: int, overrides: dict) -> bool:
    """Whether ``out`` holds a finished run of exactly this config."""
    summary, config = out / "summary.json", out / "config.json"
    if not (summary.exists() and config.exists()):
        return False
    if json.loads(summary.read_text()).get("status") not in FINISHED:
        return False
    expected = stso.RunConfig.default(name).with_overrides({**overrides, "seed": seed})
    recorded = json.loads(config.read_text())["problem_config"]
    fields = json.loads(json.dumps(dataclasses.asdict(expected.problem_config)))
    return recorded == fields and stso.RunConfig.load(config).train == expected.train


def study_run(name: str, out: Path, *, seed: int, overrides: dict, plot: bool = False) -> dict:
    """The ``summary.json`` of the run of ``name``, ``seed`` and ``overrides`` in ``out``,
    trained first (replacing what is there) unless it is current; prints the outcome of a
    training."""
    if not is_current(out, name, seed, overrides):
        start = time.perf_counter()
        stso.train(
            name, out=out, seed=seed, force=out.exists(), progress=False, plot=plot, **overrides
        )
        record = json.loads((out / "summary.json").read_text())
        outcome = (
            f"ratio {record['state_cost_ratio']:.3f}"
            if record["status"] == "completed"
            else record["message"]
        )
        print(f"{out.name}: {outcome} ({time.perf_counter() - start:.0f} s)", flush=True)
    return json.loads((out / "summary.json").read_text())
