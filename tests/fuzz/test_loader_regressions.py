"""Inputs that fuzzing broke in the knowledge-base, hand-profile and bag loaders."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest

from affordgrasp.errors import AffordGraspError, CloudFormatError, DatasetError
from affordgrasp.geometry.hand import load_hand
from affordgrasp.knowledge.store import load_kb
from tests.fuzz.targets import _bag_messages, _hands, _kb_seed, _write_bag


def test_kb_probability_beyond_a_float_is_a_dataset_error(tmp_path):
    text = _kb_seed().decode()
    first = re.search(r'\\"p\\": \[(\d+\.\d+)', text)
    path = tmp_path / "kb.ttl"
    path.write_text(text[:first.start(1)] + "1" + "0" * 400 + text[first.end(1):])
    with pytest.raises(DatasetError, match="kb.ttl"):
        load_kb(path)


def test_hand_axis_near_the_float_limit_loads_without_overflow(tmp_path):
    profile = json.loads(_hands()[1])
    profile["closing_axis"] = [1e300, 0.7071067811865476, 0.0]
    path = tmp_path / "hand.json"
    path.write_text(json.dumps(profile))
    try:
        hand = load_hand(path)  # a RuntimeWarning (overflow in the norm) fails this test
    except AffordGraspError:
        return
    axis = np.asarray(hand.closing_axis, dtype=float)
    assert np.all(np.isfinite(axis))
    np.testing.assert_allclose(np.linalg.norm(axis), 1.0)


def test_bag_whose_record_fails_the_readers_own_assertions(tmp_path):
    from affordgrasp.ros.bags import read_bag

    path = tmp_path / "in.bag"
    _write_bag(path, *_bag_messages())
    whole = bytearray(path.read_bytes())
    # rosbags asserts that a message's time equals its index entry's: change the first message's.
    message = whole.index(b"op=\x02")
    at = whole.index(b"time=", message - 64) + len(b"time=")
    whole[at] ^= 0x01
    path.write_bytes(bytes(whole))
    with pytest.raises(CloudFormatError, match="in.bag"):
        list(read_bag(path, cloud_topic="/camera/points", image_topic="/camera/image"))
