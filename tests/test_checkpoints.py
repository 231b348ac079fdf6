"""Checkpoints: what is kept (latest few + best) and an exact round trip of the train state."""

import gc
import logging
import shutil
import sys
import time
import types

import jax
import numpy as np
import pytest
from conftest import small_heat_problem

import stso_jax as stso
from stso_jax.training.checkpoints import Checkpoints, CheckpointWarning, _OrphanedReads
from stso_jax.training.core import TrainState


def _train_state(design, opt_state, iteration, lr_scale=1.0, skips=0):
    return TrainState(
        design,
        opt_state,
        np.asarray(iteration, np.int32),
        np.asarray(lr_scale, np.float32),
        np.asarray(skips, np.int32),
        design,
        opt_state,
        np.asarray(12.5, np.float32),
    )


def _state(problem, seed=0):
    design = problem.init_design(jax.random.key(seed))
    optimizer = stso.make_optimizer(problem.grid)
    return _train_state(design, optimizer.init(design), seed)


def test_keeps_the_latest_few_and_the_best(tmp_path):
    problem = small_heat_problem()
    state = _state(problem)
    # step 2 has the lowest score, step 5 a NaN one (never the best)
    scores = {1: 9.0, 2: 1.0, 3: 8.0, 4: 7.0, 5: float("nan"), 6: 6.0, 7: 5.0, 8: 4.0}
    with Checkpoints(tmp_path / "ckpt", keep=3) as ckpt:
        for step, score in scores.items():
            ckpt.save(step, state, {"loss": [float(step)]}, score)
        assert ckpt.latest_step() == 8
        assert ckpt.best_step() == 2
        assert ckpt.all_steps() == [2, 6, 7, 8]
    # a new manager on the same directory sees the same steps (what --resume relies on)
    with Checkpoints(tmp_path / "ckpt", keep=3) as ckpt:
        assert ckpt.all_steps() == [2, 6, 7, 8]
        assert ckpt.best_step() == 2


def test_a_save_killed_mid_write_is_removed_by_the_next_writer_only(tmp_path):
    """orbax writes step N as ``N.orbax-checkpoint-tmp[-TIMESTAMP]`` and renames it once whole;
    a SIGKILL or a full disk in between leaves the folder, which the next writer removes."""
    problem = small_heat_problem()
    state = _state(problem)
    directory = tmp_path / "ckpt"
    with Checkpoints(directory, keep=3) as ckpt:
        ckpt.save(1, state, {"loss": [1.0]}, 1.0)
    unfinished = ["2.orbax-checkpoint-tmp", "3.orbax-checkpoint-tmp-1734950000"]
    for name in unfinished:
        shutil.copytree(directory / "1", directory / name)
    (directory / "notes.orbax-checkpoint-tmp").mkdir()  # not a step's: kept
    with Checkpoints(directory, read_only=True) as reader:
        assert reader.all_steps() == [1]
    assert all((directory / name).is_dir() for name in unfinished)  # a reader deletes nothing
    with Checkpoints(directory, keep=3) as ckpt:
        assert ckpt.all_steps() == [1]
        ckpt.save(2, state, {"loss": [2.0]}, 2.0)
    assert sorted(p.name for p in directory.iterdir()) == ["1", "2", "notes.orbax-checkpoint-tmp"]


@pytest.mark.slow
def test_round_trip_is_exact(tmp_path):
    problem = small_heat_problem()
    state = _state(problem, seed=3)
    # a few optimiser steps so the Adam moments and the virtual positions are non-trivial
    optimizer = stso.make_optimizer(problem.grid)
    grads = jax.tree.map(lambda x: 0.1 * np.ones_like(x), state.design)
    opt_state, design = state.opt_state, state.design
    for _ in range(3):
        updates, opt_state = optimizer.update(grads, opt_state, design)
        design = jax.tree.map(lambda p, u: p + u, design, updates)
    state = _train_state(design, opt_state, 3, lr_scale=0.25, skips=2)
    history = {"loss": [0.5, -1.25, 3.0e-8], "validation_state_cost_mean": [np.nan, 2.0, np.nan]}
    with Checkpoints(tmp_path / "ckpt") as ckpt:
        ckpt.save(3, state, history, 1.0)
    with Checkpoints(tmp_path / "ckpt") as ckpt:
        restored, restored_history = ckpt.restore(_state(problem, seed=7))
    assert jax.tree.structure(restored) == jax.tree.structure(state)
    for a, b in zip(jax.tree.leaves(restored), jax.tree.leaves(state)):
        assert np.asarray(a).dtype == np.asarray(b).dtype
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert restored_history.keys() == history.keys()
    for column, values in history.items():
        np.testing.assert_array_equal(restored_history[column], values)


def test_a_checkpoint_of_another_structure_is_refused_not_set_aside(tmp_path, caplog):
    problem = small_heat_problem()
    with Checkpoints(tmp_path / "ckpt") as ckpt:
        ckpt.save(1, _state(problem), {"loss": [1.0]}, 1.0)
    shapes = "design/actuators/position is \\(2, 1\\) there, \\(3, 1\\) here"
    layers = "it has design/policy/params/Dense_2/bias, .* which this run does not"
    for other, detail in (
        (small_heat_problem(n_actuators=3), shapes),
        (small_heat_problem(hidden=(8,)), layers),
    ):
        with Checkpoints(tmp_path / "ckpt") as ckpt:
            with pytest.raises(ValueError, match=f"does not match this run's state.*{detail}"):
                ckpt.restore(_state(other))
            with pytest.raises(ValueError, match=f"does not match this run's state.*{detail}"):
                ckpt.restore(_state(other), step=1)
    assert sorted(p.name for p in (tmp_path / "ckpt").iterdir()) == ["1"]
    # refused from the stored metadata, before orbax reads any array: a read that fails
    # leaves the others' asyncio tasks with errors nobody retrieves, logged when collected
    # (seen here with the filter that quiets those of a damaged checkpoint taken off)
    asyncio_logger = logging.getLogger("asyncio")
    for quiet in [f for f in asyncio_logger.filters if isinstance(f, _OrphanedReads)]:
        asyncio_logger.removeFilter(quiet)
    with caplog.at_level(logging.ERROR, logger="asyncio"):
        gc.collect()
    assert not [r for r in caplog.records if "never retrieved" in r.getMessage()]


def test_a_reader_follows_the_best_checkpoint_and_names_a_step_deleted_under_it(tmp_path):
    # a reader lists the steps when it opens; a run training meanwhile then saves a new best,
    # and its rotation deletes the old best (keep=2: the latest two and the best)
    problem = small_heat_problem()
    directory = tmp_path / "ckpt"
    writer = Checkpoints(directory, keep=2)
    for step, score in ((1, 1.0), (2, 5.0), (3, 6.0)):
        writer.save(step, _state(problem, seed=step), {"loss": [score]}, score)
    with Checkpoints(directory, keep=2, read_only=True) as reader:
        assert reader.all_steps() == [1, 2, 3] and reader.best_step() == 1
        writer.save(4, _state(problem, seed=4), {"loss": [0.5]}, 0.5)
        assert sorted(p.name for p in directory.iterdir()) == ["3", "4"]
        state, _ = reader.restore(_state(problem), "best")
        assert int(state.iteration) == 4  # the new best, not an orbax FileNotFoundError
        writer.save(5, _state(problem, seed=5), {"loss": [7.0]}, 7.0)  # deletes step 3
        with pytest.raises(
            ValueError,
            match=r"checkpoint 3 in .* was deleted while it was read"
            r".* are now \[4, 5\]",
        ):
            reader.restore(_state(problem), 3)
    writer.close()


def test_an_unreadable_checkpoint_is_one_warning_not_a_page_of_orbax_tracebacks(
    tmp_path, monkeypatch, caplog
):
    # orbax's restore fails on the first missing array and closes its event loop while the
    # other reads complete: their callbacks (sys.unraisablehook) and never-retrieved errors
    # (asyncio's logger) came out as dozens of tracebacks in about half of such restores
    reached = []
    monkeypatch.setattr(sys, "unraisablehook", reached.append)
    problem = small_heat_problem()
    directory = tmp_path / "ckpt"
    with Checkpoints(directory) as writer:
        for step in (1, 2):
            writer.save(step, _state(problem, seed=step), {"loss": [1.0]}, float(step))
    for path in (directory / "2" / "state").rglob("*"):
        if path.is_file() and path.parent.name == "d":  # the arrays, not the metadata
            path.unlink()
    with caplog.at_level(logging.ERROR, logger="asyncio"):
        for _ in range(8):
            with Checkpoints(directory, read_only=True) as reader:
                with pytest.warns(CheckpointWarning, match="checkpoint 2 .* cannot be read"):
                    state, _ = reader.restore(_state(problem))
            assert int(state.iteration) == 1
        with Checkpoints(directory, read_only=True) as reader:  # asked for by its step
            with pytest.raises(ValueError, match=r"checkpoint 2 in .* cannot be read \(Value"):
                reader.restore(_state(problem), 2)
        time.sleep(0.2)  # the last reads complete
        gc.collect()
        assert not [r for r in caplog.records if "never retrieved" in r.getMessage()]
        assert not reached
        # what is not an orphaned read still goes where it went
        other = types.SimpleNamespace(exc_value=RuntimeError("Event loop is closed"))
        other.exc_traceback, other.exc_type, other.err_msg, other.object = None, None, None, None
        sys.unraisablehook(other)
        assert reached == [other]
        logging.getLogger("asyncio").error("Task exception was never retrieved\nfuture: mine")
        assert [r.getMessage() for r in caplog.records][-1].endswith("future: mine")


def test_a_checkpoint_that_is_never_the_best_is_written_as_strict_json(tmp_path):
    """An interrupt's checkpoint scores +inf, and a window with a NaN iteration NaN: orbax's
    metrics file holds the largest float instead, which strict JSON readers accept, and such a
    checkpoint is still never the best while another one has a score."""
    import json

    def strict(text):
        return json.loads(text, parse_constant=lambda name: pytest.fail(f"{name} in JSON"))

    state = _state(small_heat_problem())
    with Checkpoints(tmp_path / "ckpt", keep=3) as ckpt:
        for step, score in {1: float("inf"), 2: 3.0, 3: float("nan")}.items():
            ckpt.save(step, state, {"loss": [float(step)]}, score)
        assert ckpt.best_step() == 2
    files = [p for p in (tmp_path / "ckpt").rglob("*") if p.is_file()]
    texts = [p.read_text() for p in files if p.read_bytes()[:1] in (b"{", b"[")]
    assert any('"score"' in t for t in texts)
    for text in texts:
        strict(text)


def test_a_damaged_checkpoint_s_reason_is_one_line_cut_at_a_word():
    from stso_jax.training.checkpoints import _brief

    tensorstore = Exception(
        'Encountered error while reading array index: NOT_FOUND: "d/0a" in OCDBT\n database '
        "See full TensorStore details: <bound method pybind11_detail_function_record_v1_"
    )
    assert _brief(tensorstore) == (
        'Encountered error while reading array index: NOT_FOUND: "d/0a" in OCDBT database'
    )
    long = _brief(Exception("word " * 100))
    assert long.endswith("word ...") and len(long) <= 164
