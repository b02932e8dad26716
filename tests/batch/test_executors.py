"""Executors and batch prediction: the same results, errors and progress on every executor."""

from __future__ import annotations

import json
import os
import shutil
import sys
import uuid
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from affordgrasp.batch.jobs import BackboneSpec, PipelineSpec, ViewItem, image_features, predict_views
from affordgrasp.cli import app
from affordgrasp.datasets.builtin import build_builtin, load_builtin
from affordgrasp.errors import DatasetError, InputError, UnknownLabelError
from affordgrasp.batch.executors import LocalExecutor, ProcessExecutor, make_executor
from affordgrasp.batch.ray_executor import RayExecutor

runner = CliRunner()
TIMING_KEYS = ("timings_s", "time_s")


@pytest.fixture(scope="module")
def tiny_set(tmp_path_factory):
    """Two objects (lemon, domino), one view each."""
    root = tmp_path_factory.mktemp("batch") / "set"
    build_builtin(root, views=1, elevations_deg=(45.0,), objects=["lemon", "domino"], seed=0)
    return root


@pytest.fixture(scope="module")
def ray_cluster():
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=2, include_dashboard=False, logging_level="ERROR", _node_ip_address="127.0.0.1")
    # Ray's workers do not see the test folder on their path: send this module's helpers by value.
    module = sys.modules[__name__]
    ray.cloudpickle.register_pickle_by_value(module)
    yield ray
    ray.cloudpickle.unregister_pickle_by_value(module)
    ray.shutdown()


@pytest.fixture(params=["local", "process", "ray"])
def executor(request):
    if request.param == "ray":
        request.getfixturevalue("ray_cluster")
        return RayExecutor()
    return LocalExecutor() if request.param == "local" else ProcessExecutor(2)


def _without_timings(value):
    if isinstance(value, dict):
        return {k: _without_timings(v) for k, v in value.items() if k not in TIMING_KEYS}
    if isinstance(value, list):
        return [_without_timings(v) for v in value]
    return value


# Workers import these by name, so they live at module level.
def reciprocal(x: int) -> float:
    return 1.0 / x


@dataclass(frozen=True)
class CountingSetup:
    """Leaves one file per build in ``directory``, named by the building process."""

    directory: Path

    def build(self) -> int:
        (self.directory / f"{os.getpid()}-{uuid.uuid4().hex}").touch()
        return os.getpid()


@dataclass(frozen=True)
class FailingSetup:
    def build(self) -> int:
        raise DatasetError("expected a model file, got none")


def builder_and_runner(builder_pid: int, item: int) -> tuple[int, int]:
    return builder_pid, os.getpid()


def test_predict_views_gives_the_same_results_on_every_executor(tiny_set, ray_cluster):
    spec = PipelineSpec()
    runs = {}
    for name, executor in (("local", LocalExecutor()), ("process", ProcessExecutor(2)), ("ray", RayExecutor())):
        calls, stages = [], set()

        def progress(stage: str, done: int, total: int) -> None:
            stages.add(stage)
            calls.append((done, total))

        results = predict_views(tiny_set, spec, executor=executor, room="kitchen", seed=3, progress=progress)
        assert calls == [(1, 2), (2, 2)]
        assert stages == {"predicting"}
        assert all(r.ok for r in results), [r.error for r in results]
        runs[name] = [_without_timings(r.value) for r in results]
    views = load_builtin(tiny_set).views
    assert [(line["view"], line["object"]) for line in runs["local"]] == [(v.rgb_path.name, v.object_name)
                                                                           for v in views]
    assert runs["process"] == runs["local"]
    assert runs["ray"] == runs["local"]
    json.dumps(runs["local"], allow_nan=False)  # JSON-ready
    assert runs["local"][0]["attributes"]["environment"]["best"] == "kitchen"


def test_a_view_depends_on_its_seed_and_index_not_on_the_others(tiny_set, tmp_path):
    executor = LocalExecutor()
    both = predict_views(tiny_set, PipelineSpec(), executor=executor, seed=0)
    other_seed = predict_views(tiny_set, PipelineSpec(), executor=executor, seed=1)
    assert _without_timings(both[0].value) != _without_timings(other_seed[0].value)
    # A damaged second view: the first is predicted as before, the second reported with its input.
    damaged = tmp_path / "set"
    shutil.copytree(tiny_set, damaged)
    cloud = load_builtin(damaged).views[1].cloud_path
    cloud.write_bytes(cloud.read_bytes()[:200])
    results = predict_views(damaged, PipelineSpec(), executor=executor, seed=0)
    assert _without_timings(results[0].value) == _without_timings(both[0].value)
    failed = results[1]
    assert not failed.ok and failed.value is None
    assert isinstance(failed.item, ViewItem) and failed.item.index == 1 and failed.item.view.cloud_path == cloud
    assert failed.error.startswith("CloudFormatError") and cloud.name in failed.error


def test_an_unknown_room_fails_before_any_view(tiny_set):
    calls = []
    with pytest.raises(UnknownLabelError, match="garage"):
        predict_views(tiny_set, PipelineSpec(), executor=LocalExecutor(), room="garage",
                      progress=lambda stage, done, total: calls.append(done))
    assert calls == []
    with pytest.raises(UnknownLabelError, match="reasoner"):
        PipelineSpec(reasoner="oracle")


def test_a_failing_item_is_reported_and_the_rest_finish(executor):
    calls = []
    items = [4, 0, 2, 5, 1]
    results = executor.map(reciprocal, items, progress=lambda stage, done, total: calls.append((done, total)))
    assert [r.item for r in results] == items
    assert [r.value for r in results] == [0.25, None, 0.5, 0.2, 1.0]
    assert results[1].error.startswith("ZeroDivisionError") and all(r.ok for i, r in enumerate(results) if i != 1)
    assert sorted(calls) == [(k, 5) for k in range(1, 6)] and calls[-1] == (5, 5)
    assert executor.map(reciprocal, []) == []


def test_progress_is_reported_under_the_stage_named_to_map():
    calls = []
    LocalExecutor().map(reciprocal, [1, 2], progress=lambda *call: calls.append(call), stage="reciprocals")
    assert calls == [("reciprocals", 1, 2), ("reciprocals", 2, 2)]
    calls.clear()
    LocalExecutor().map(reciprocal, [4], progress=lambda *call: calls.append(call))
    assert calls == [("items", 1, 1)]


def test_the_setup_is_built_once_per_worker(executor, tmp_path):
    results = executor.map(builder_and_runner, range(8), setup=CountingSetup(tmp_path))
    assert all(r.ok for r in results)
    builds = [p.name.split("-")[0] for p in tmp_path.iterdir()]
    assert len(builds) == len(set(builds))  # no worker built twice
    assert {str(pid) for pid, _ in (r.value for r in results)} == set(builds)
    assert all(builder == worker for builder, worker in (r.value for r in results))  # each used its own
    if isinstance(executor, LocalExecutor):
        assert builds == [str(os.getpid())]
    else:
        assert 1 <= len(builds) <= 2 and str(os.getpid()) not in builds


def test_a_setup_that_cannot_be_built_fails_the_map(executor):
    with pytest.raises(DatasetError, match="model file"):
        executor.map(builder_and_runner, range(3), setup=FailingSetup())


def test_image_features_are_the_same_on_every_executor(tiny_set, tmp_path):
    paths = [v.rgb_path for v in load_builtin(tiny_set).views]
    local, local_probs = image_features(paths, BackboneSpec(), executor=LocalExecutor())
    cached, cached_probs = image_features(paths, BackboneSpec(tmp_path / "cache"), executor=ProcessExecutor(2))
    assert local.shape == (2, 1280) and local_probs.shape == (2, 1000)
    np.testing.assert_array_equal(cached, local)
    np.testing.assert_array_equal(cached_probs, local_probs)
    assert len(list((tmp_path / "cache").iterdir())) == 2
    with pytest.raises(DatasetError, match="missing.png"):
        image_features([*paths, tmp_path / "missing.png"], BackboneSpec(), executor=LocalExecutor())


def test_train_attributes_on_a_process_pool(tiny_set, tmp_path):
    summaries = []
    for name, extra in (("local", []), ("process", ["--workers", "2"])):
        out = tmp_path / f"{name}.npz"
        result = runner.invoke(app, ["train", "attributes", "--data", "builtin", str(tiny_set), "--split", "all",
                                     "--out", str(out), "--cache", str(tmp_path / name), "--executor", name, *extra,
                                     "--json"])
        assert result.exit_code == 0, result.output
        summaries.append({k: v for k, v in json.loads(result.stdout).items() if k != "model"})
    assert summaries[0] == summaries[1] and summaries[0]["images"] == 2
    result = runner.invoke(app, ["train", "attributes", "--data", "builtin", str(tiny_set), "--out",
                                 str(tmp_path / "x.npz"), "--executor", "local", "--workers", "2"])
    assert result.exit_code == 3 and "local executor" in result.stderr


def test_make_executor_names_and_options(monkeypatch):
    assert isinstance(make_executor("local"), LocalExecutor)
    assert make_executor("process", workers=3).workers == 3
    assert ProcessExecutor().workers == os.cpu_count()
    for kwargs in ({"name": "threads"}, {"name": "local", "workers": 2}, {"name": "process", "ray_address": "auto"},
                   {"name": "process", "workers": 0}):
        with pytest.raises(InputError):
            make_executor(**kwargs)
    with pytest.raises(InputError, match="fork"):
        ProcessExecutor(2, start_method="fork")
    with pytest.raises(InputError, match="top-level function"):
        ProcessExecutor(1).map(lambda x: x, [1])
    monkeypatch.setattr("affordgrasp.batch.ray_executor.util.find_spec", lambda name: None)
    with pytest.raises(InputError, match=r"pip install 'affordgrasp\[ray\]'"):
        make_executor("ray")
