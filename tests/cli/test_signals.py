"""SIGTERM and SIGINT while a command writes: one line, a non-zero exit, nothing half-written.

Each test runs the real command line in a subprocess, waits until the command is at work
(its first file or scratch folder appears) or a seeded random moment, sends the signal, and
then checks that no target file is partial and no hidden ``.NAME.<hex>.tmp`` is left. A
command that finished before the signal must have written everything.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from affordgrasp.datasets.builtin import is_built, load_builtin
from tests.cli.test_predict_bag import CLOUDS, _write_bag
from tests.terminal import default_stop_signals

_ENTRY = "from affordgrasp.cli import main; main()"
_SETTLE_S = 60.0  # the most a stopped command may take to clean up and exit
_PID = [0]  # the command running now (for _workers_of)


def _stop(args: list[str], *, cwd: Path, rng: np.random.Generator, signum: int = signal.SIGTERM,
          started: Callable[[], bool] | None = None, delay_s: tuple[float, float] = (0.0, 1.0),
          group: bool = False, group_left: bool = False) -> tuple[int, str]:
    """Run ``affordgrasp ARGS``; once ``started()`` holds (or at once without it) wait a random
    ``delay_s`` and send ``signum`` (to the whole process group with ``group``, as a terminal's
    Ctrl-C is). Return the exit code and stderr; with ``group_left``, first check that no process
    of the command's group outlived it."""
    proc = subprocess.Popen([sys.executable, "-c", _ENTRY, *args], cwd=cwd, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True, start_new_session=True,
                            preexec_fn=default_stop_signals)
    _PID[:] = [proc.pid]
    try:
        deadline = time.monotonic() + _SETTLE_S
        while started is not None and not started() and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.02)
        time.sleep(rng.uniform(*delay_s))
        if proc.poll() is None:
            if group:
                os.killpg(proc.pid, signum)
            else:
                proc.send_signal(signum)
        _, stderr = proc.communicate(timeout=_SETTLE_S)
        if group_left:
            assert _group_ends(proc.pid), "a worker process outlived the command"
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    return proc.returncode, stderr


def _group_ends(pgid: int, within_s: float = 10.0) -> bool:
    deadline = time.monotonic() + within_s
    while time.monotonic() < deadline:
        try:
            os.killpg(pgid, 0)
        except ProcessLookupError:
            return True
        time.sleep(0.05)
    return False


def _stopped_cleanly(code: int, stderr: str, signum: int = signal.SIGTERM) -> bool:
    """True if the command was stopped (one line, 128 + signum); False if it finished first."""
    assert "Traceback" not in stderr, stderr
    if code == 0:
        return False
    assert code == 128 + signum, stderr
    lines = [line for line in stderr.splitlines() if line.strip()]
    assert lines[-1] == f"error: {'terminated' if signum == signal.SIGTERM else 'interrupted'} " \
                        f"({signal.Signals(signum).name})", stderr
    assert all(line.startswith(("warning: ", "error: ", "building ")) for line in lines), stderr
    return True


def _no_temporaries(root: Path) -> None:
    left = sorted(str(p) for p in root.rglob(".*.tmp")) + sorted(str(p) for p in root.rglob(".*.tmp/*"))
    assert not left, left


def _has(folder: Path, pattern: str = "*") -> Callable[[], bool]:
    return lambda: folder.exists() and any(folder.rglob(pattern))


def _made(folder: Path) -> Callable[[], bool]:
    """Whether the command has made its output folder (its first act once it runs)."""
    return folder.is_dir


def _workers_of(pid_holder: list[int]) -> Callable[[], bool]:
    """Whether the process in ``pid_holder`` has started a pool worker (Linux /proc)."""
    def started() -> bool:
        for stat in Path("/proc").glob("[0-9]*/stat"):
            try:
                ppid = int(stat.read_text().rsplit(")", 1)[1].split()[1])
                if ppid == pid_holder[0] and b"spawn_main" in (stat.parent / "cmdline").read_bytes():
                    return True
            except (OSError, IndexError, ValueError):
                continue
        return False

    return started


def test_predict_bag_out_bag(small_builtin, tmp_path):
    bag = _write_bag(small_builtin, tmp_path / "objects.bag", 1, None, images=False, broken=False)
    out = tmp_path / "grasps"  # a ROS 2 bag: a folder, built in a hidden scratch folder beside it
    code, stderr = _stop(["predict", "--bag", str(bag), "--cloud-topic", CLOUDS, "--out-bag", str(out),
                          "--model", "none"], cwd=tmp_path, rng=np.random.default_rng(1),
                         started=_has(tmp_path, ".grasps.*.tmp"), delay_s=(0.0, 0.5))
    if _stopped_cleanly(code, stderr):
        assert not out.exists()
    else:
        assert (out / "metadata.yaml").is_file()
    _no_temporaries(tmp_path)
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(["objects.bag", *(["grasps"] if out.exists() else [])])


def test_data_build_resumes(tmp_path):
    out = tmp_path / "builtin"
    args = ["data", "build", "--out", str(out), "--views", "1", "--objects", "lemon", "--executor", "local"]
    code, stderr = _stop(args, cwd=tmp_path, rng=np.random.default_rng(2), started=_has(out, "*.png"),
                         delay_s=(0.0, 1.0))
    _no_temporaries(tmp_path)
    if _stopped_cleanly(code, stderr):
        assert not is_built(out)  # the index is written last: a stopped build is never taken for a whole one
        rerun = subprocess.run([sys.executable, "-c", _ENTRY, *args], cwd=tmp_path, capture_output=True, text=True,
                               check=False)
        assert rerun.returncode == 0, rerun.stderr
    dataset = load_builtin(out)  # every file the index lists is there and complete
    assert [v.object_name for v in dataset.views] == ["lemon"] * 3
    for view in dataset.views:
        assert len(view.load_cloud().points_m) == view.n_points
        assert view.load_rgb().ndim == 3


def test_train_attributes(small_builtin, tmp_path):
    out, cache = tmp_path / "models" / "heads.npz", tmp_path / "cache"
    code, stderr = _stop(["train", "attributes", "--data", "builtin", str(small_builtin), "--out", str(out),
                          "--cache", str(cache), "--executor", "local"], cwd=tmp_path, rng=np.random.default_rng(3),
                         started=_made(cache), delay_s=(0.0, 1.5))
    _no_temporaries(tmp_path)
    if _stopped_cleanly(code, stderr):
        assert not out.exists()
    else:
        assert np.load(out, allow_pickle=False).files


def test_demo(small_builtin, tmp_path):
    out = tmp_path / "report"
    code, stderr = _stop(["demo", "--data", str(small_builtin), "--out", str(out), "--models", str(tmp_path / "models"),
                          "--cache", str(tmp_path / "cache")], cwd=tmp_path, rng=np.random.default_rng(4),
                         started=_made(out), delay_s=(0.0, 1.5))
    _no_temporaries(tmp_path)
    if _stopped_cleanly(code, stderr):
        assert not (out / "index.html").exists()
    else:
        assert (out / "index.html").read_text().rstrip().endswith("</html>")


def test_evaluate_kb(small_builtin, tmp_path):
    out = tmp_path / "results"
    code, stderr = _stop(["evaluate", "kb", str(small_builtin), "--protocol", "split", "--out", str(out),
                          "--cache", str(tmp_path / "cache"), "--executor", "local"], cwd=tmp_path,
                         rng=np.random.default_rng(5), started=_made(out), delay_s=(0.0, 1.5))
    _no_temporaries(tmp_path)
    if not _stopped_cleanly(code, stderr):
        assert json.loads(next(out.glob("*.json")).read_text())


def test_batch_interrupted_on_a_process_pool(small_builtin, tmp_path):
    """Ctrl-C reaches the workers too (the terminal signals the whole group): they print nothing."""
    out = tmp_path / "results.jsonl"
    code, stderr = _stop(["predict", "--batch", str(small_builtin), "--out", str(out), "--executor", "process",
                          "--workers", "2", "--model", "none"], cwd=tmp_path, rng=np.random.default_rng(6),
                         signum=signal.SIGINT, group=True, started=_workers_of(_PID), delay_s=(0.0, 1.0),
                         group_left=True)
    _no_temporaries(tmp_path)
    if _stopped_cleanly(code, stderr, signal.SIGINT):
        assert not out.exists()
    else:
        assert len(out.read_text().splitlines()) == len(load_builtin(small_builtin).views)


def test_batch_terminated_on_a_process_pool(small_builtin, tmp_path):
    """SIGTERM reaches the caller alone: it stops its workers, which leave no process behind."""
    out = tmp_path / "results.jsonl"
    code, stderr = _stop(["predict", "--batch", str(small_builtin), "--out", str(out), "--executor", "process",
                          "--workers", "2", "--model", "none"], cwd=tmp_path, rng=np.random.default_rng(7),
                         started=_workers_of(_PID), delay_s=(0.0, 1.0), group_left=True)
    _no_temporaries(tmp_path)
    if _stopped_cleanly(code, stderr):
        assert not out.exists()
    else:
        assert len(out.read_text().splitlines()) == len(load_builtin(small_builtin).views)
