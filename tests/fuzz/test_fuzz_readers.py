"""Fuzzing every reader: mutated valid files, and property-based headers and bytes.

The contract for each input: the library's own error or a valid result (see
:mod:`tests.fuzz.targets`); never another exception, a hang or an allocation the file cannot
justify. The mutation cases run in worker processes with a time limit and a memory cap
(:mod:`tests.fuzz.runner`); this is the fast subset, ``scripts/fuzz_readers.py`` the full run.
"""

from __future__ import annotations

import io
import struct
import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from affordgrasp.errors import AffordGraspError
from affordgrasp.io.clouds import read_cloud
from tests.fuzz.mutator import MUTATIONS, mutate
from tests.fuzz.runner import run_cases
from tests.fuzz.targets import TARGETS, check_result, seed_is_valid

FAST_CASES = 20
FAST_SEED = 0
CLOUD_TARGETS = [name for name, target in TARGETS.items() if target.kind == "cloud"]


@pytest.mark.parametrize("name", sorted(TARGETS))
def test_seed_files_are_valid(name):
    seed_is_valid(name)  # mutations of a file the reader already refuses would test nothing


@pytest.mark.parametrize("name", sorted(TARGETS))
def test_mutated_files_end_in_a_clean_error_or_a_valid_result(name):
    counts, failures = run_cases([(name, k) for k in range(FAST_CASES)], seed=FAST_SEED, jobs=1,
                                 timeout_s=60.0, memory_bytes=1 << 30)
    assert sum(counts[name].values()) == FAST_CASES
    assert not failures, "\n".join(map(str, failures))


def test_mutator_is_deterministic_and_changes_its_input():
    data = bytes(range(256)) * 4
    for name, operation in MUTATIONS.items():
        first = operation(data, np.random.default_rng(5))
        assert first == operation(data, np.random.default_rng(5)), name
    changed = [mutate(data, np.random.default_rng(k))[0] != data for k in range(50)]
    assert sum(changed) >= 45


def test_runner_reports_hangs_and_memory_kills(monkeypatch):
    """The harness itself: a case past its time limit is a hang, an allocation past the cap a memory kill."""
    import time

    from tests.fuzz import targets

    def hang(path):
        time.sleep(30)

    def hog(path):
        return np.ones(1 << 31, dtype=np.uint8)  # 2 GiB, past the 256 MiB cap

    def crash(path):
        raise KeyError("not the library's error")

    monkeypatch.setitem(targets.TARGETS, "hang", targets.Target("hang", "cloud", lambda: [b"x"], ".xyz", hang))
    monkeypatch.setitem(targets.TARGETS, "hog", targets.Target("hog", "cloud", lambda: [b"x"], ".xyz", hog))
    monkeypatch.setitem(targets.TARGETS, "crash", targets.Target("crash", "cloud", lambda: [b"x"], ".xyz", crash))
    counts, failures = run_cases([("hang", 0), ("hog", 0), ("crash", 0)], seed=0, jobs=2, timeout_s=1.0,
                                 memory_bytes=256 << 20)
    assert counts["hang"]["hang"] == 1 and counts["hog"]["memory"] == 1 and counts["crash"]["crash"] == 1
    assert {f.outcome for f in failures} == {"hang", "memory", "crash"}
    assert "KeyError" in next(f.detail for f in failures if f.outcome == "crash")


# --------------------------------------------------------------------------- property-based


def _outcome(path: Path, load=read_cloud, kind: str = "npy") -> str:
    """``'error'`` or ``'valid'``; anything else fails the test."""
    try:
        result = load(path)
    except AffordGraspError:
        return "error"
    check_result(kind, result)
    return "valid"


_SCRATCH = settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
_NUMBERS = st.one_of(st.integers(-(2**70), 2**70).map(str), st.floats(allow_nan=True, allow_infinity=True).map(repr),
                     st.sampled_from(["1e300", "-1e300", "1e-300", "nan", "inf", "0", "abc", ""]))


@_SCRATCH
@given(points=st.integers(-5, 2**40), count=st.integers(-3, 2**33),
       size=st.sampled_from(["1", "2", "4", "8", "3", "x"]), viewpoint=st.lists(_NUMBERS, min_size=0, max_size=8),
       encoding=st.sampled_from(["ascii", "binary", "binary_compressed"]), body=st.binary(max_size=200))
def test_pcd_header_values(tmp_path, points, count, size, viewpoint, encoding, body):
    header = (f"VERSION 0.7\nFIELDS x y z h\nSIZE 4 4 4 {size}\nTYPE F F F F\nCOUNT 1 1 1 {count}\nWIDTH {points}\n"
              f"HEIGHT 1\nVIEWPOINT {' '.join(viewpoint)}\nPOINTS {points}\nDATA {encoding}\n")
    path = tmp_path / "h.pcd"
    path.write_bytes(header.encode() + body)
    _outcome(path)


@_SCRATCH
@given(counts=st.lists(st.integers(-(2**65), 2**65), min_size=1, max_size=3),
       fmt=st.sampled_from(["ascii", "binary_little_endian", "binary_big_endian"]),
       list_type=st.sampled_from(["uchar", "int", "uint"]), body=st.binary(max_size=300))
def test_ply_header_counts(tmp_path, counts, fmt, list_type, body):
    header = f"ply\nformat {fmt} 1.0\nelement vertex {counts[0]}\nproperty float x\nproperty float y\nproperty float z\n"
    for k, count in enumerate(counts[1:]):
        header += f"element face{k} {count}\nproperty list {list_type} int vertex_indices\n"
    path = tmp_path / "h.ply"
    path.write_bytes(header.encode() + b"end_header\n" + body)
    _outcome(path)


@_SCRATCH
@given(shape=st.lists(st.integers(-3, 2**45), max_size=3),
       descr=st.sampled_from(["<f8", "<f4", "|u1", "|O", "<U3", "<c16", "V8", "bogus"]),
       fortran=st.booleans(), body=st.binary(max_size=200), suffix=st.sampled_from([".npy", ".npz"]))
def test_npy_header_shapes(tmp_path, shape, descr, fortran, body, suffix):
    extents = ", ".join(map(str, shape)) + ("," if len(shape) == 1 else "")
    header = f"{{'descr': '{descr}', 'fortran_order': {fortran}, 'shape': ({extents}), }}"
    header = header.encode().ljust(118) + b"\n"
    npy = b"\x93NUMPY\x01\x00" + struct.pack("<H", len(header)) + header + body
    path = tmp_path / f"h{suffix}"
    if suffix == ".npz":
        import zipfile

        stream = io.BytesIO()
        with zipfile.ZipFile(stream, "w") as archive:
            archive.writestr("points.npy", npy)
        npy = stream.getvalue()
    path.write_bytes(npy)
    _outcome(path)


_MAGIC = [b"", b"ply\n", b"ply\nformat ascii 1.0\nelement vertex 2\n", b"VERSION 0.7\nFIELDS x y z\n",
          b"\x93NUMPY\x01\x00", b"PK\x03\x04", b"\x89PNG\r\n\x1a\n", b"#RAW", b"1 2 3\n"]


@_SCRATCH
@given(magic=st.sampled_from(_MAGIC), body=st.binary(max_size=400),
       suffix=st.sampled_from([".pcd", ".ply", ".npy", ".npz", ".xyz", ".txt"]))
def test_arbitrary_bytes_behind_a_magic(tmp_path, magic, body, suffix):
    path = tmp_path / f"b{suffix}"
    path.write_bytes(magic + body)
    _outcome(path)


@_SCRATCH
@given(magic=st.sampled_from([b"", b"\x89PNG\r\n\x1a\n", b"\xff\xd8\xff", b"II*\x00", b"GIF89a", b"BM"]),
       body=st.binary(max_size=400))
def test_arbitrary_image_bytes(tmp_path, magic, body):
    from affordgrasp.io.images import load_image_array

    path = tmp_path / "i.png"
    path.write_bytes(magic + body)
    _outcome(path, lambda p: (load_image_array(p), load_image_array(p, mode="RGB")), "image")


@settings(max_examples=60, deadline=None)
@given(name=st.sampled_from(CLOUD_TARGETS), case=st.integers(0, 2**31))
def test_mutated_cloud_files_in_process(name, case):
    """The cloud readers are cheap enough to fuzz here too, with hypothesis choosing the cases."""
    target = TARGETS[name]
    data, _ = target.case(FAST_SEED + 1, case)
    with tempfile.TemporaryDirectory() as scratch:
        _outcome(target.write(data, Path(scratch)), target.load, name)

