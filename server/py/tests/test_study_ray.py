"""`intervene study --train --ray` on a local Ray head (README "The study on a cluster").

Starts a head (`ray start --head --num-cpus 2`), trains a tiny plan (`--only 2v2/hard`, the ten
seeds, `--samples` of ten iterations each) as Ray tasks, kills one run's trainer with SIGKILL once
its first checkpoint is written, and checks that Ray retried the task and that the run resumed from
its checkpoint with no iteration lost or repeated; then that `intervene study --runs` evaluates the
result. Needs Ray and target/release/intervene; runs from `scripts/test-python --ray` (which
installs requirements-ray.txt and sets INTERVENE_RAY_TEST=1), otherwise skipped.
"""

import json
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[3]
BIN = REPO / "target" / "release" / "intervene"
ITERATION = 10240  # samples per training iteration asked (intervene train's batch)
ITERATIONS = 10

pytestmark = pytest.mark.skipif(os.environ.get("INTERVENE_RAY_TEST") != "1", reason="Ray test: run `scripts/test-python --ray`")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _stop_head(temp_dir: str):
    """Stops this test's head only: the processes whose command lines name its temp dir (the GCS,
    the raylet and their helpers; the workers exit with the raylet). `ray stop` would stop every
    Ray instance on the machine."""
    def ours():
        pids = []
        for proc in Path("/proc").iterdir():
            if proc.name.isdigit() and int(proc.name) != os.getpid():
                try:
                    if temp_dir.encode() in (proc / "cmdline").read_bytes():
                        pids.append(int(proc.name))
                except OSError:
                    pass
        return pids

    for sig in (signal.SIGTERM, signal.SIGKILL):
        for pid in ours():
            try:
                os.kill(pid, sig)
            except ProcessLookupError:
                pass
        deadline = time.time() + 15
        while ours() and time.time() < deadline:
            time.sleep(0.2)


@pytest.fixture
def ray_head():
    ray_cli = Path(sys.executable).parent / "ray"
    if not ray_cli.exists():
        pytest.skip("no `ray` command beside this Python")
    port = _free_port()
    # A short temp dir: Ray's sockets live under it, and socket paths are limited to 107 bytes.
    temp_dir = tempfile.mkdtemp(prefix="ray-", dir="/tmp")
    env = dict(os.environ, RAY_AUTH_MODE="disabled", PATH=f"{ray_cli.parent}:{os.environ['PATH']}")
    try:
        start = subprocess.run(
            [str(ray_cli), "start", "--head", "--num-cpus", "2", "--port", str(port), "--disable-usage-stats",
             "--include-dashboard=false", f"--temp-dir={temp_dir}"],
            env=env, capture_output=True, text=True, timeout=180,
        )
        assert start.returncode == 0, start.stderr[-3000:]
        yield f"127.0.0.1:{port}", env
    finally:
        _stop_head(temp_dir)
        shutil.rmtree(temp_dir, ignore_errors=True)


def _metrics(run: Path):
    return [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines() if line.strip()]


def test_a_killed_run_is_retried_by_ray_and_resumes_from_its_checkpoint(ray_head, tmp_path):
    if not BIN.exists():
        pytest.skip(f"{BIN} is not built (cargo build --release -p intervene-cli)")
    address, env = ray_head
    env = dict(env, INTERVENE_PYTHON=sys.executable, RUST_BACKTRACE="0")
    runs, out = tmp_path / "runs", tmp_path / "out"
    cmd = [str(BIN), "study", "--train", "--runs", str(runs), "--out", str(out), "--ray", address,
           "--only", "2v2/hard", "--samples", str(ITERATIONS * ITERATION), "-n", "4"]
    started = time.time()
    study = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    # The victim: the first run whose first checkpoint (iteration 5) is written, killed with
    # SIGKILL so that it saves nothing more.
    victim = None
    deadline = time.time() + 600
    while victim is None:
        assert study.poll() is None, study.stdout.read()[-4000:]
        assert time.time() < deadline, "no run reached its first checkpoint"
        for seed in range(1, 11):
            run = runs / "2v2" / "hard" / f"seed-{seed}"
            state = run / "latest" / "state.json"
            lock = run.parent / f"seed-{seed}.lock"
            if state.exists() and not (run / "done").exists() and lock.exists():
                try:
                    iteration = json.loads(state.read_text())["iteration"]
                    pid = int(lock.read_text().split()[0])
                except (ValueError, KeyError, IndexError, json.JSONDecodeError):
                    continue
                if iteration < ITERATIONS:
                    try:
                        os.kill(pid, signal.SIGKILL)
                    except ProcessLookupError:
                        continue
                    victim = run
                    break
        time.sleep(0.2)
    output, _ = study.communicate(timeout=900)
    wall = time.time() - started
    assert study.returncode == 0, output[-4000:]
    key = f"2v2/hard/{victim.name}"
    assert f"{key} retrying (attempt 2)" in output, output[-4000:]
    assert "10 done, 0 failed, 0 stopped; 1 needed a retry" in output, output[-4000:]
    # Every run is done; the victim's iterations continue from its checkpoint, none lost or twice.
    for seed in range(1, 11):
        run = runs / "2v2" / "hard" / f"seed-{seed}"
        assert (run / "done").exists(), run
        its = [m["iteration"] for m in _metrics(run)]
        assert its == list(range(1, ITERATIONS + 1)), (run, its)
    log = (victim.parent / f"{victim.name}.log").read_text()
    resumed = re.findall(rf"resuming {re.escape(str(victim))} from its checkpoint: iteration (\d+)", log)
    assert len(resumed) == 1 and 5 <= int(resumed[0]) < ITERATIONS, log[-3000:]
    # Ten whole iterations (of 10,300 samples: the batch rounds up to whole sequences).
    assert json.loads((victim / "latest" / "state.json").read_text())["global_step"] >= ITERATIONS * ITERATION
    # A second invocation continues the study: here, with every run done, it trains nothing.
    again = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=900)
    assert again.returncode == 0 and "every selected run is done" in again.stdout, again.stdout + again.stderr[-3000:]
    # The tables of the study came after the training, and a later `study` evaluates the runs.
    assert (out / "table1.md").exists()
    again = subprocess.run([str(BIN), "study", "--runs", str(runs), "--out", str(tmp_path / "again"), "-n", "4"],
                           env=env, capture_output=True, text=True, timeout=900)
    assert again.returncode == 0, again.stderr[-3000:]
    table = (tmp_path / "again" / "table1.md").read_text()
    assert "## 2v2, `sim`" in table and "| hard | 10 |" in table, table
    print(f"tiny plan on Ray (10 runs x {ITERATIONS} iterations, 2 CPUs, one retry): {wall:.0f} s")


def test_a_python_without_ray_gets_the_install_line(tmp_path):
    if not BIN.exists():
        pytest.skip(f"{BIN} is not built")
    venv = tmp_path / "bare"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True, timeout=120)
    r = subprocess.run([str(BIN), "study", "--train", "--runs", str(tmp_path / "runs"), "--ray", "auto",
                        "--only", "2v2/hard/seed-1", "--samples", "10240"],
                       env=dict(os.environ, INTERVENE_PYTHON=str(venv / "bin" / "python"), RUST_BACKTRACE="0"),
                       capture_output=True, text=True, timeout=120)
    assert r.returncode != 0
    assert "cannot import ray" in r.stderr and "pip install 'ray==2.60.0'" in r.stderr, r.stderr
    assert not (tmp_path / "runs" / "2v2").exists(), "nothing started"
    shutil.rmtree(venv)
