"""``predict --bag`` with messages it cannot use: each is listed on its own line, the results of
the others are written, and the exit code is 5, as for ``predict --batch`` with failed items."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Writer2
from typer.testing import CliRunner

from affordgrasp.cli import app
from affordgrasp.cli._common import EXIT_PARTIAL
from affordgrasp.datasets.builtin import load_builtin
from tests.cli.test_predict_bag import CLOUDS, IMAGES, T0, _cloud, _image, _store

runner = CliRunner()
_LAYOUT = dict(width=None, dtype="f4", bigendian=False, color=None)


def _write(root, path, clouds, images):
    """A ROS 2 (MCAP) bag; ``clouds`` and ``images`` are lists of ``"good"``, ``"truncated"``,
    ``"two points"`` (a cloud that decodes but cannot be modelled) or ``"yuv"`` (an image in an
    encoding the reader does not take), 0.5 s apart, each image stamped 10 ms before its cloud."""
    ts = _store(2)
    view = next(v for v in load_builtin(root).views if v.object_name == "mug")
    cloud = view.load_cloud()
    pick = np.sort(np.random.default_rng(0).choice(len(cloud.points_m), min(600, len(cloud.points_m)), replace=False))
    points = cloud.points_m[pick]
    records = []
    for k, kind in enumerate(clouds):
        stamp = T0 + k * 500_000_000
        some = points[:2] if kind == "two points" else points
        records.append((CLOUDS, stamp + 40_000_000, _cloud(ts, 2, some, None, stamp_ns=stamp, frame_id="head_camera",
                                                           truncate=3 if kind == "truncated" else 0, **_LAYOUT)))
    for k, kind in enumerate(images):
        stamp = T0 + k * 500_000_000
        image = _image(ts, 2, view.load_rgb(), stamp_ns=stamp - 10_000_000)
        if kind == "yuv":
            image = dataclasses.replace(image, encoding="yuv422")
        records.append((IMAGES, stamp + 20_000_000, image))
    with Writer2(path, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        connections = {topic: writer.add_connection(topic, msgtype, typestore=ts) for topic, msgtype in
                       ((CLOUDS, "sensor_msgs/msg/PointCloud2"), (IMAGES, "sensor_msgs/msg/Image"))}
        for topic, log_ns, message in sorted(records, key=lambda r: r[1]):
            writer.write(connections[topic], log_ns, ts.serialize_cdr(message, message.__msgtype__))
    return path


def _about_messages(stderr):
    """The warnings about single messages (the pipeline may warn about a cloud it did predict)."""
    return [line for line in stderr.splitlines() if line.startswith(("warning: skipped ", f"warning: {CLOUDS} "))]


def _marker_arrays(path):
    with AnyReader([path]) as reader:
        return [reader.deserialize(raw, c.msgtype).markers[1].header.stamp
                for c, _, raw in reader.messages() if c.topic == "/affordgrasp/markers"]


def test_skipped_and_failed_messages_are_listed_and_the_rest_written(small_builtin, tmp_path):
    bag = _write(small_builtin, tmp_path / "objects", ["good", "truncated", "two points", "good"], ["yuv", "good"])
    out = tmp_path / "grasps"
    result = runner.invoke(app, ["predict", "--bag", str(bag), "--cloud-topic", CLOUDS, "--image-topic", IMAGES,
                                 "--out-bag", str(out), "--model", "none"])
    assert result.exit_code == EXIT_PARTIAL, result.output
    warnings = _about_messages(result.stderr)
    assert len(warnings) == 3, result.stderr
    assert warnings[0].startswith(f"warning: skipped {IMAGES} message 0 (stamp {T0 - 10_000_000} ns): ")
    assert "'yuv422'" in warnings[0]
    assert warnings[1].startswith(f"warning: skipped {CLOUDS} message 1 (stamp {T0 + 500_000_000} ns): ")
    assert "truncated" in warnings[1]
    assert warnings[2].startswith(f"warning: {CLOUDS} message 2: ")
    assert all(line.startswith("warning: ") for line in result.stderr.splitlines() if line.strip()), result.stderr
    # The two usable messages are predicted, printed and written.
    assert [line.split(" (")[0] for line in result.stdout.splitlines() if line.startswith("message ")] == [
        "message 0", "message 3"]
    summary = result.stdout.strip().splitlines()[-1]
    assert summary.startswith("2 of 4 messages predicted (1 skipped, 1 failed, 1 images skipped) -> ")
    assert summary.endswith("; each skipped or failed message is listed above")
    stamps = _marker_arrays(out)
    assert [s.sec * 10**9 + s.nanosec for s in stamps] == [T0, T0 + 1_500_000_000]


def test_a_skipped_image_alone_makes_the_run_partial(small_builtin, tmp_path):
    """Every cloud is predicted, but the one whose image could not be read without it."""
    bag = _write(small_builtin, tmp_path / "objects", ["good", "good"], ["good", "yuv"])
    result = runner.invoke(app, ["predict", "--bag", str(bag), "--cloud-topic", CLOUDS, "--image-topic", IMAGES,
                                 "--model", "none", "--json"])
    assert result.exit_code == EXIT_PARTIAL, result.output
    lines = [json.loads(line) for line in result.stdout.splitlines()]
    assert [line["index"] for line in lines] == [0, 1]
    assert [line["image_stamp_ns"] for line in lines] == [T0 - 10_000_000, None]
    warnings = _about_messages(result.stderr)
    assert len(warnings) == 1 and warnings[0].startswith(f"warning: skipped {IMAGES} message 1 ")
    assert result.stderr.strip().splitlines()[-1] == (
        "2 of 2 messages predicted (0 skipped, 0 failed, 1 images skipped); each skipped or failed message is listed "
        "above")


@pytest.mark.parametrize("images", [[], ["good", "good"]])
def test_a_bag_read_whole_exits_0(small_builtin, tmp_path, images):
    bag = _write(small_builtin, tmp_path / "objects", ["good", "good"], images)
    args = ["--image-topic", IMAGES] if images else []
    result = runner.invoke(app, ["predict", "--bag", str(bag), "--cloud-topic", CLOUDS, *args, "--model", "none"])
    assert result.exit_code == 0, result.output
    assert not _about_messages(result.stderr), result.stderr
    assert result.stdout.strip().splitlines()[-1] == (
        "2 of 2 messages predicted (0 skipped, 0 failed" + (", 0 images skipped" if images else "") + ")")
