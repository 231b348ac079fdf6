"""Configs: the JSON round trip of every registered problem's, overrides by (dotted) field
name, one-line errors naming the field, and the field descriptions ``stso show`` prints."""

import warnings

import pytest

from stso_jax.config import (
    OptimizerConfig,
    TrainConfig,
    attribute_docs,
    describe_fields,
    field_paths,
    parse_assignment,
    resolve_path,
)
from stso_jax.problems import registry
from stso_jax.problems.heat1d import Heat1DConfig
from stso_jax.training.run_config import RunConfig, RunVersionWarning


def test_every_registered_config_round_trips_through_json(tmp_path):
    for name in registry.names():
        run_config = RunConfig.default(name)
        run_config.save(tmp_path / f"{name}.json")
        assert RunConfig.load(tmp_path / f"{name}.json") == run_config
    changed = RunConfig.default("heat1d").with_overrides(
        {
            "regions": [[0.1, 0.2, 0.5]],
            "hidden": [16, 8],
            "use_time": True,
            "kappa": 500,
            "estimator": "direct",
            "min_width": 0.01,
            "devices": None,
            "eval_every": 3,
        }
    )
    assert changed.problem_config.regions == ((0.1, 0.2, 0.5),)
    assert changed.problem_config.hidden == (16, 8)
    assert changed.problem_config.kappa == 500.0 and isinstance(changed.problem_config.kappa, float)
    assert changed.train.estimator == "direct" and changed.train.eval_every == 3
    changed.save(tmp_path / "changed.json")
    assert RunConfig.load(tmp_path / "changed.json") == changed


def test_a_config_file_without_a_field_warns_naming_it_and_the_default_it_takes(tmp_path):
    """A run saved before a field existed loads with that field's current default: the load
    says which fields and which values, so a resumed or evaluated run does not silently differ
    from the one that was trained."""
    run_config = RunConfig.default("heat1d").with_overrides({"kappa": 500, "b2": 0.99})
    data = run_config.to_dict()
    del data["problem_config"]["use_time"]
    del data["train_config"]["optimizer"]["b1"]
    with pytest.warns(RunVersionWarning) as caught:
        loaded = RunConfig.from_dict(data, origin="old/config.json")
    (message,) = [str(w.message) for w in caught]
    assert "old/config.json has no value for" in message
    assert "problem_config.use_time = False" in message
    assert "train_config.optimizer.b1 = 0.9" in message
    assert "kappa" not in message and "b2" not in message
    assert loaded.problem_config.kappa == 500.0 and loaded.train.optimizer.b2 == 0.99
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a complete file loads without a word
        assert RunConfig.from_dict(run_config.to_dict()) == run_config


def test_overrides_reach_every_field():
    run_config = RunConfig.default("heat1d")
    for section, config in (
        ("problem_config", run_config.problem_config),
        ("train", run_config.train),
    ):
        for path in field_paths(type(config)):
            value = config
            for part in path.split("."):
                value = getattr(value, part)
            updated = getattr(run_config.with_overrides({path: value}), section)
            for part in path.split("."):
                updated = getattr(updated, part)
            assert updated == value, path
    updated = run_config.with_overrides(
        {"n_points": 32, "iterations": 7, "snap": "round", "optimizer.b2": 0.99}
    )
    assert updated.problem_config.n_points == 32
    assert updated.train.iterations == 7 and updated.train.optimizer.snap == "round"
    assert updated.train.optimizer.b2 == 0.99
    # a nested config takes the fields given; a dict-valued field is replaced whole
    nested = run_config.with_overrides({"optimizer": {"b2": 0.9}}).train.optimizer
    assert nested.b2 == 0.9 and nested.b1 == run_config.train.optimizer.b1
    rates = run_config.with_overrides({"learning_rates": {"gain": 0.1}})
    assert rates.train.optimizer.learning_rates == {"gain": 0.1}
    for value in ({}, {"other": 1.0}):
        again = rates.with_overrides({"optimizer.learning_rates": value})
        assert again.train.optimizer.learning_rates == value


@pytest.mark.parametrize(
    "assignment, field",
    [
        ("n_points=2", "n_points"),
        ("kappa=-1", "kappa"),
        ("init_low=abc", "init_low"),
        ("hidden=[0]", "hidden"),
        ("regions=[[0.2, 0.3]]", "regions"),
        ("estimator=newton", "estimator"),
        ("rollouts=0", "rollouts"),
        ("policy_lr=-1e-3", "policy_lr"),
        ("use_time=maybe", "use_time"),
        ("no_such_field=1", "no_such_field"),
        ("starts=0", "starts"),
        ("starts=65", "starts"),
        ("lr_schedule=linear", "lr_schedule"),
    ],
)
def test_bad_values_name_the_field(assignment, field):
    name, value = parse_assignment(assignment)
    with pytest.raises(ValueError, match=field):
        RunConfig.default("heat1d").with_overrides({name: value})


def test_screening_may_not_be_longer_than_the_run():
    with pytest.raises(ValueError, match=r"start_iterations must be an integer in \[1, 400\]"):
        TrainConfig(starts=2, start_iterations=401)
    TrainConfig(iterations=5)  # one start: the default screening length is not checked
    with pytest.raises(ValueError, match="start_iterations"):
        TrainConfig(start_iterations=0)


def test_parse_assignment_reads_json_then_strings():
    assert parse_assignment("kappa=500") == ("kappa", 500)
    assert parse_assignment("estimator=direct") == ("estimator", "direct")
    assert parse_assignment("hidden=[32, 32]") == ("hidden", (32, 32))
    assert parse_assignment("min_width=null") == ("min_width", None)
    assert parse_assignment("use_time=true") == ("use_time", True)
    with pytest.raises(ValueError, match="FIELD=VALUE"):
        parse_assignment("kappa")


def test_dotted_paths_and_their_unique_last_parts():
    paths = field_paths(TrainConfig)
    assert "optimizer.b2" in paths and "iterations" in paths and "optimizer" not in paths
    assert resolve_path(TrainConfig, "policy_lr") == "optimizer.policy_lr"
    assert resolve_path(TrainConfig, "optimizer.b1") == "optimizer.b1"
    assert resolve_path(TrainConfig, "nothing") is None


def test_a_name_in_both_configs_needs_its_prefix():
    # a problem config with a field named like a training field
    import dataclasses

    @dataclasses.dataclass(frozen=True)
    class Clash:
        seed: int = 1

    run_config = RunConfig("clash", Clash(), TrainConfig())
    with pytest.raises(ValueError, match="write problem.seed or train.seed"):
        run_config.with_overrides({"seed": 3})
    changed = run_config.with_overrides({"problem.seed": 3, "train.seed": 4})
    assert changed.problem_config.seed == 3 and changed.train.seed == 4


def test_field_docs_come_from_the_class_and_its_bases():
    docs = attribute_docs(Heat1DConfig)
    assert docs["n_points"] == "interior grid nodes (>= 4)."
    assert docs["kappa"] == "state cost weight (> 0)."  # from TaskFields
    assert docs["init_low"] == docs["init_high"]  # "a, b: text" documents both
    shown = {f.name: f for f in describe_fields(RunConfig.default("heat1d").train)}
    assert shown["optimizer.b2"].type == "float" and shown["optimizer.b2"].default == 0.999
    assert shown["devices"].type == "int | None".replace("None", "null")


def test_bad_optimizer_and_guard_values_name_the_field():
    with pytest.raises(ValueError, match="b2 must be in"):
        OptimizerConfig(b2=1.0)
    with pytest.raises(ValueError, match="max_cost_jump must be a number > 1"):
        TrainConfig(max_cost_jump=0.5)
    # a factor below 1 shrank the rates after every accepted update; -1 flipped their sign
    for bad in (-1.0, 0.5, float("nan"), "a", True):
        with pytest.raises(ValueError, match="lr_recovery must be a number >= 1"):
            TrainConfig(lr_recovery=bad)
    assert TrainConfig(lr_recovery=1).lr_recovery == 1
    with pytest.raises(ValueError, match="seed must be an integer in"):
        TrainConfig(seed=2**63)
    with pytest.raises(ValueError, match="optimizer.policy_lr must be"):
        RunConfig.default("heat1d").with_overrides({"optimizer": {"policy_lr": -1.0}})


def test_every_registered_factory_has_a_config_with_defaults():
    for name in registry.names():
        entry = registry.get(name)
        assert entry.description and entry.default_config() is not None


def test_a_misspelt_field_is_answered_with_the_closest_one():
    with pytest.raises(ValueError, match=r"unknown field 'kapa' \(did you mean 'kappa'\?\)"):
        RunConfig.default("heat1d").with_overrides({"kapa": 5.0})
    with pytest.raises(ValueError, match=r"did you mean 'policy_lr'\?"):
        RunConfig.default("heat1d").with_overrides({"policy_lrr": 5.0})


def test_literal_fields_take_only_their_values():
    import dataclasses
    from typing import Literal

    from stso_jax.config import coerce_field, describe_type

    hint = Literal["a", "b"]
    assert coerce_field("mode", hint, "b") == "b"
    with pytest.raises(ValueError, match=r'mode must be one of "a", "b", got \'c\''):
        coerce_field("mode", hint, "c")
    with pytest.raises(ValueError, match="mode must be one of 1, 2"):
        coerce_field("mode", Literal[1, 2], True)  # True == 1, but not an allowed value
    assert describe_type(hint) == '"a" | "b"'

    @dataclasses.dataclass(frozen=True)
    class Config:
        mode: Literal["a", "b"] = "a"

    from stso_jax.config import with_overrides

    assert with_overrides(Config(), {"mode": "b"}).mode == "b"
    with pytest.raises(ValueError, match="mode must be one of"):
        with_overrides(Config(), {"mode": "c"})
