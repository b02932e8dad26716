"""Load, soak and fault run of ``affordgrasp serve`` on 127.0.0.1.

1. Baseline: in-process ``Pipeline.predict`` on the cloud (one thread), median of ``--baseline-runs``.
2. The service (``--workers`` worker processes, queue ``--queue``, a bearer token) in a subprocess.
3. One client, one request at a time, ``--single-runs`` requests: p50 end to end, against the
   baseline (the service's own overhead: HTTP, the NPY body, the pool, the JSON answer).
4. ``--clients`` concurrent clients for ``--duration`` seconds: every answer is a 200 or a 503
   beyond the cap (anything else is a failure); p50 and p99 latency, throughput, resident
   memory (server and workers) at start and end. ``--soak`` runs this for ``--soak-duration``
   seconds instead and reports memory once a minute (growth under 10 % is the target).
5. ``--malformed`` malformed requests (truncated and corrupted files, NaN, wrong content types,
   ``--huge-mb`` MB bodies (``--huge`` of them), empty bodies, bad JSON, unknown rooms, a
   wrong token): each must be a 4xx with a one-line JSON error, and after each one a good
   request (a raw fit of 400 points) must be answered exactly as before; every 50th check is a
   full prediction compared with the first one.
6. SIGTERM with ``--clients`` predictions in flight: all answered, exit code 0.

The cloud: a 4 cm cylinder on a table, 4,000 points (``affordgrasp.service.worker.warm_cloud``).
Prints the calibration ``python -m timeit "sum(range(1000000))"`` first.

Run: ``nice -n 10 .venv/bin/python benchmarks/service_load.py [--duration 60] [--malformed 1000] [--soak]``.
"""

from __future__ import annotations

import argparse
import io
import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import httpx  # noqa: E402
import numpy as np  # noqa: E402

from affordgrasp.service.worker import warm_cloud  # noqa: E402

TOKEN = "benchmark-token"
NPY = "application/x-npy"


def _npy(array: np.ndarray) -> bytes:
    buffer = io.BytesIO()
    np.save(buffer, array)
    return buffer.getvalue()


def _calibration() -> str:
    out = subprocess.run([sys.executable, "-m", "timeit", "sum(range(1000000))"], capture_output=True, text=True)
    return out.stdout.strip()


def _baseline(points: np.ndarray, runs: int) -> float:
    from affordgrasp.perception.backbone import EfficientNetLite0
    from affordgrasp.pipeline.core import Pipeline

    pipeline = Pipeline(backbone=EfficientNetLite0(num_threads=1))
    times = []
    for k in range(runs + 2):
        start = time.perf_counter()
        pipeline.predict(points, room="kitchen", frame_id="camera", rng=np.random.default_rng(0))
        if k >= 2:
            times.append(time.perf_counter() - start)
    return float(np.median(times))


def _rss_kb(pid: int) -> int:
    """Resident memory of ``pid`` and all its descendants, kB."""
    total, todo = 0, [pid]
    while todo:
        current = todo.pop()
        try:
            status = Path(f"/proc/{current}/status").read_text()
            total += int(next(line.split()[1] for line in status.splitlines() if line.startswith("VmRSS:")))
            for task in Path(f"/proc/{current}/task").iterdir():
                todo += [int(c) for c in (task / "children").read_text().split()]
        except (OSError, StopIteration):
            continue
    return total


def _free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def _start(args: argparse.Namespace, folder: Path) -> tuple[subprocess.Popen, str]:
    token = folder / "token"
    token.write_text(TOKEN)
    token.chmod(0o600)
    port = _free_port()
    log = open(folder / "server.log", "wb")  # noqa: SIM115  kept open while the server runs
    process = subprocess.Popen([sys.executable, "-c", "from affordgrasp.cli import main; main()", "serve",
                                "--port", str(port), "--workers", str(args.workers), "--queue", str(args.queue),
                                "--token-file", str(token), "--deadline", "120", "--log-level", "warning"],
                               stdout=log, stderr=subprocess.STDOUT)
    url = f"http://127.0.0.1:{port}"
    start = time.monotonic()
    while True:
        if process.poll() is not None:
            raise SystemExit(f"the server exited: {(folder / 'server.log').read_text()}")
        try:
            if httpx.get(f"{url}/readyz", timeout=5).status_code == 200:
                break
        except httpx.TransportError:
            pass
        time.sleep(0.2)
    print(f"server ready in {time.monotonic() - start:.1f} s ({args.workers} worker processes, queue {args.queue})")
    return process, url


def _load(url: str, body: bytes, clients: int, duration_s: float, pid: int, report_every_s: float | None):
    headers = {"Content-Type": NPY, "Authorization": f"Bearer {TOKEN}"}
    results: list[tuple[int, float]] = []
    failures: list[str] = []
    stop = time.monotonic() + duration_s
    lock = threading.Lock()

    def client() -> None:
        with httpx.Client(timeout=300) as session:
            while time.monotonic() < stop:
                start = time.perf_counter()
                try:
                    answer = session.post(f"{url}/v1/predict", params={"room": "kitchen"}, content=body,
                                          headers=headers)
                    status = answer.status_code
                    if status == 200:
                        answer.json()["grasps"]
                except (httpx.HTTPError, ValueError, KeyError) as exc:
                    status = -1
                    with lock:
                        failures.append(f"{type(exc).__name__}: {exc}")
                with lock:
                    results.append((status, time.perf_counter() - start))
                if status == 503:
                    time.sleep(float(answer.headers.get("Retry-After", "1")) / 10)

    rss = [(0.0, _rss_kb(pid))]
    threads = [threading.Thread(target=client) for _ in range(clients)]
    began = time.monotonic()
    for thread in threads:
        thread.start()
    while any(t.is_alive() for t in threads):
        time.sleep(1.0)
        now = time.monotonic() - began
        if report_every_s and now - rss[-1][0] >= report_every_s:
            rss.append((now, _rss_kb(pid)))
            print(f"  {now:6.0f} s: {len(results)} answers, RSS {rss[-1][1] / 1024:.0f} MB", flush=True)
    rss.append((time.monotonic() - began, _rss_kb(pid)))
    return results, failures, rss


def _malformed(url: str, count: int, huge: int, huge_mb: int, points: np.ndarray, files: dict[str, bytes]) -> None:
    auth = {"Authorization": f"Bearer {TOKEN}"}
    small = _npy(points[::10])
    good_headers = {**auth, "Content-Type": NPY}

    def good_fit() -> dict:
        answer = httpx.post(f"{url}/v1/fit", params={"raw": "true", "units": "m"}, content=small, headers=good_headers,
                            timeout=120)
        assert answer.status_code == 200, answer.text
        payload = answer.json()
        del payload["timings_s"], payload["fit"]["time_s"]
        return payload

    def good_predict() -> dict:
        answer = httpx.post(f"{url}/v1/predict", content=files["npy"], headers=good_headers, timeout=120)
        assert answer.status_code == 200, answer.text
        payload = answer.json()
        del payload["timings_s"], payload["fit"]["time_s"]
        return payload

    reference_fit, reference_predict = good_fit(), good_predict()
    pcd, ply = files["pcd"], bytearray(files["ply"])
    ply[20:40] = b"\xff" * 20
    kinds = [
        ("truncated pcd", lambda i: dict(content=pcd[: len(pcd) * (i % 9 + 1) // 10], headers={"Content-Type": "application/x-pcd"})),
        ("corrupted ply", lambda i: dict(content=bytes(ply), headers={"Content-Type": "application/x-ply"})),
        ("random bytes", lambda i: dict(content=np.random.default_rng(i).bytes(1 + i % 4000), headers={"Content-Type": NPY})),
        ("NaN", lambda i: dict(content=b'{"points": [[NaN, 1, 2]]}', headers={"Content-Type": "application/json"})),
        ("wrong content type", lambda i: dict(content=files["npy"], headers={"Content-Type": "text/plain"})),
        ("empty body", lambda i: dict(content=b"", headers={"Content-Type": NPY})),
        ("bad JSON", lambda i: dict(content=b'{"points": [[1, 2', headers={"Content-Type": "application/json"})),
        ("unknown room", lambda i: dict(content=files["npy"], params={"room": f"moon-{i}"}, headers={"Content-Type": NPY})),
        ("wrong token", lambda i: dict(content=files["npy"], headers={"Content-Type": NPY, "Authorization": "Bearer nope"})),
    ]
    huge_every = max(1, count // max(huge, 1)) if huge else 0
    tally: dict[str, list[int]] = {}
    started = time.monotonic()
    for i in range(count):
        if huge and i % huge_every == huge_every - 1 and sum(len(v) for k, v in tally.items() if k.startswith("huge")) < huge:
            name = f"huge {huge_mb} MB"
            request = dict(content=iter([b"\0" * 2**20] * huge_mb), headers={"Content-Type": NPY})
        else:
            name, make = kinds[i % len(kinds)]
            request = make(i)
        request.setdefault("headers", {})
        request["headers"] = {**auth, **request["headers"]}
        answer = httpx.post(f"{url}/v1/predict", timeout=120, **request)
        text = answer.text
        one_line = text.count("\n") <= 1 and set(json.loads(text)) == {"error"}
        if not (400 <= answer.status_code < 500 and one_line):
            raise SystemExit(f"malformed request {i} ({name}) got {answer.status_code}: {text[:300]}")
        tally.setdefault(name, []).append(answer.status_code)
        if good_fit() != reference_fit:
            raise SystemExit(f"after malformed request {i} ({name}) a good fit was answered differently")
        if i % 50 == 49 and good_predict() != reference_predict:
            raise SystemExit(f"after malformed request {i} ({name}) a good prediction was answered differently")
    print(f"{count} malformed requests in {time.monotonic() - started:.0f} s: every one a 4xx with a one-line JSON "
          f"error, and a good request answered as before after each")
    for name, statuses in tally.items():
        print(f"  {name:<20} {len(statuses):5d}  statuses {sorted(set(statuses))}")


def _sigterm(process: subprocess.Popen, url: str, body: bytes, in_flight: int) -> None:
    headers = {"Content-Type": NPY, "Authorization": f"Bearer {TOKEN}"}
    answers: list[int] = []
    threads = [threading.Thread(target=lambda: answers.append(
        httpx.post(f"{url}/v1/predict", content=body, headers=headers, timeout=300).status_code))
        for _ in range(in_flight)]
    for thread in threads:
        thread.start()
    auth = {"Authorization": f"Bearer {TOKEN}"}
    waited = time.monotonic() + 120
    while time.monotonic() < waited:  # until every request is in: read, and waiting or computing
        text = httpx.get(f"{url}/metrics", headers=auth, timeout=30).text
        gauges = [float(line.split()[1]) for line in text.splitlines()
                  if line.startswith(("affordgrasp_queue_depth ", "affordgrasp_jobs_running "))]
        if sum(gauges) >= in_flight:
            break
        time.sleep(0.05)
    start = time.monotonic()
    process.send_signal(signal.SIGTERM)
    for thread in threads:
        thread.join()
    code = process.wait(timeout=300)
    print(f"SIGTERM with {in_flight} requests sent: answers {sorted(answers)}, exit code {code} "
          f"{time.monotonic() - start:.1f} s after the signal")


def _percentiles(latencies: list[float]) -> str:
    p50, p99 = np.percentile(latencies, [50, 99]) if latencies else (float("nan"), float("nan"))
    return f"p50 {1e3 * p50:.0f} ms, p99 {1e3 * p99:.0f} ms"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--clients", type=int, default=8)
    parser.add_argument("--duration", type=float, default=60.0)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--queue", type=int, default=16)
    parser.add_argument("--baseline-runs", type=int, default=20)
    parser.add_argument("--single-runs", type=int, default=20)
    parser.add_argument("--malformed", type=int, default=1000)
    parser.add_argument("--huge", type=int, default=5, help="How many of the malformed requests are huge bodies.")
    parser.add_argument("--huge-mb", type=int, default=200)
    parser.add_argument("--soak", action="store_true", help="Run the load for --soak-duration, memory every minute.")
    parser.add_argument("--soak-duration", type=float, default=600.0)
    args = parser.parse_args()

    print(f"calibration: python -m timeit \"sum(range(1000000))\": {_calibration()}")
    points = warm_cloud(seed=3)
    body = _npy(points)
    baseline = _baseline(points, args.baseline_runs)
    print(f"in-process Pipeline.predict, one thread: median {1e3 * baseline:.0f} ms over {args.baseline_runs} runs")

    from affordgrasp.io.clouds import write_cloud

    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        files = {"npy": body, "pcd": write_cloud(folder / "c.pcd", points).read_bytes(),
                 "ply": write_cloud(folder / "c.ply", points).read_bytes()}
        process, url = _start(args, folder)
        try:
            single: list[float] = []
            headers = {"Content-Type": NPY, "Authorization": f"Bearer {TOKEN}"}
            with httpx.Client(timeout=300) as session:
                for k in range(args.single_runs + 2):
                    start = time.perf_counter()
                    answer = session.post(f"{url}/v1/predict", params={"room": "kitchen"}, content=body,
                                          headers=headers)
                    assert answer.status_code == 200, answer.text
                    if k >= 2:
                        single.append(time.perf_counter() - start)
            p50_single = float(np.median(single))
            print(f"one client: {_percentiles(single)} over {len(single)} requests; p50 / in-process = "
                  f"{p50_single / baseline:.2f}")

            duration = args.soak_duration if args.soak else args.duration
            results, failures, rss = _load(url, body, args.clients, duration, process.pid,
                                           60.0 if args.soak else None)
            ok = [t for s, t in results if s == 200]
            refused = sum(s == 503 for s, _ in results)
            other = [s for s, _ in results if s not in (200, 503)]
            print(f"{args.clients} clients for {duration:.0f} s: {len(ok)} answered, {refused} refused (503), "
                  f"{len(other)} failed {sorted(set(other)) or ''}{(' ' + failures[0]) if failures else ''}")
            print(f"  latency {_percentiles(ok)}; throughput {len(ok) / duration:.2f} /s "
                  f"(in-process, one thread: {1 / baseline:.2f} /s)")
            growth = 100.0 * (rss[-1][1] - rss[0][1]) / rss[0][1]
            print(f"  resident memory (server and workers): {rss[0][1] / 1024:.0f} MB -> {rss[-1][1] / 1024:.0f} MB "
                  f"({growth:+.1f} %)")

            if args.malformed:
                _malformed(url, args.malformed, args.huge, args.huge_mb, points, files)
            _sigterm(process, url, body, args.clients)
        finally:
            if process.poll() is None:
                process.kill()
                process.wait()


if __name__ == "__main__":
    main()
