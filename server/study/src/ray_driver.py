"""The Ray driver of `intervene study --train --ray ADDRESS` (server/study/src/ray.rs runs it with
$INTERVENE_PYTHON and hands it the plan as JSON on stdin).

One Ray task per run of the plan that is not done, with `num_cpus` set to the run's threads. A
task runs `intervene study-task --runs RUNS --key KEY ...` on its node: the same program, at the
same path, on every node; the run folders on storage that every node shares. study-task starts
or resumes the run from its `latest/` checkpoint, as the one-machine scheduler does, and exits
non-zero if the run failed or its trainer was killed; the task then raises `RunFailed`, which
Ray retries (`max_retries`), and the retry resumes from the checkpoint. A lost node or a killed
worker is retried by Ray the same way.

Events go to stdout as JSON lines, which ray.rs prints: {"run", "status": queued | running |
retrying | done | failed | stopped | not_started, "attempt", "node", "log", "error"}, then {"summary": {...}}.
SIGINT (ray.rs forwards its Ctrl-C) writes a stop file in the runs' root (shared storage), which
every task looks for once a second: a running task sends SIGTERM to its study-task, whose trainer
saves its checkpoint, waits for it and reports the run stopped; a task that starts after it
trains nothing. Not `ray.cancel`, which does not interrupt a task waiting on a child process, and
no `ray.get` in a task: a task blocked in it lends its CPU to the next run.
"""

import json
import os
import signal
import subprocess
import sys
import time

spec = json.load(sys.stdin)


def emit(**event):
    print(json.dumps(event), flush=True)


try:
    import ray
except ImportError as e:
    print(
        f"study --train --ray: {sys.executable} cannot import ray ({e}); install it with "
        f"`{sys.executable} -m pip install 'ray=={spec['ray_version']}'`, or name a Python that has it "
        "in INTERVENE_PYTHON",
        file=sys.stderr,
    )
    sys.exit(3)


class RunFailed(Exception):
    """A run's study-task exited non-zero: retried."""


class RunImpossible(Exception):
    """A run cannot start on this node (no program at the path): not retried."""


@ray.remote
class Progress:
    """Where the tasks report that they started (an attempt count per run). The tasks only send
    to it: a task blocked in ray.get gives its CPU back to the scheduler, which would start a
    second run on it."""

    def __init__(self):
        self.attempts, self.events = {}, []

    def started(self, key, node):
        self.attempts[key] = self.attempts.get(key, 0) + 1
        self.events.append({"run": key, "status": "running", "attempt": self.attempts[key], "node": node})
        return self.attempts[key]

    def drain(self):
        events, self.events = self.events, []
        return events


def _die_with_parent():
    """In the child: SIGTERM when this worker dies (Linux), so that study-task saves and exits."""
    try:
        import ctypes

        ctypes.CDLL(None).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def _last_line(path):
    try:
        with open(path, "rb") as f:
            f.seek(0, os.SEEK_END)
            f.seek(max(0, f.tell() - 4096))
            lines = [line for line in f.read().decode("utf-8", "replace").splitlines() if line.strip()]
        return lines[-1] if lines else ""
    except OSError:
        return ""


def train_run(progress, exe, runs, key, threads, samples, log, stop_file):
    """One run on this node (a Ray task): study-task, its output appended to the run's log."""
    node = ray.util.get_node_ip_address()
    if not os.access(exe, os.X_OK):
        raise RunImpossible(
            f"node {node} has no intervene program at {exe}: put it at the same path on every node "
            "(on the shared filesystem, say)"
        )
    if os.path.exists(stop_file):
        return {"node": node, "stopped": True, "started": False}
    progress.started.remote(key, node)
    cmd = [exe, "study-task", "--runs", runs, "--key", key, "--threads", str(threads)]
    if samples is not None:
        cmd += ["--samples", str(samples)]
    os.makedirs(os.path.dirname(log), exist_ok=True)
    with open(log, "ab") as out:
        child = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=out, stderr=out,
                                 start_new_session=True, preexec_fn=_die_with_parent)
    stopped = False
    while True:
        try:
            child.wait(timeout=1.0)
            break
        except subprocess.TimeoutExpired:
            if not stopped and os.path.exists(stop_file):
                # One SIGTERM, which study-task forwards to the trainer: it saves and exits.
                child.send_signal(signal.SIGTERM)
                stopped = True
    # study-task exits 0 only for a run that reached its samples, stopped or not.
    if stopped and child.returncode != 0:
        return {"node": node, "stopped": True}
    if child.returncode != 0:
        raise RunFailed(f"on {node}: {_last_line(log) or f'exit status {child.returncode}'}")
    return {"node": node, "stopped": False}


def main():
    try:
        ray.init(address=spec["address"], log_to_driver=False, configure_logging=False)
    except ConnectionError as e:
        print(
            f"study --train --ray: cannot connect to the Ray cluster at {spec['address']}: {e}. Is it up "
            "(`ray status --address ...`)? If it uses token authentication (Ray's default for `ray start`), "
            "export RAY_AUTH_MODE=token and its token (RAY_AUTH_TOKEN, or ~/.ray/auth_token) here too.",
            file=sys.stderr,
        )
        sys.exit(4)
    progress = Progress.remote()
    # This invocation's stop file, on the shared storage every task sees; removed at the end.
    stop_file = os.path.join(spec["runs"], f".study-ray-stop-{os.getpid()}-{int(time.time())}")
    task = ray.remote(train_run)
    pending = {}
    for job in spec["jobs"]:
        ref = task.options(
            num_cpus=job["threads"],
            max_retries=spec["retries"],
            retry_exceptions=[RunFailed],
            name=f"intervene train {job['key']}",
        ).remote(progress, spec["exe"], spec["runs"], job["key"], job["threads"], spec["samples"], job["log"], stop_file)
        pending[ref] = job
        emit(run=job["key"], status="queued", log=job["log"])
    seen_attempts = {}
    done, failed, stopped = [], [], []

    def report_progress():
        for e in ray.get(progress.drain.remote()):
            if e["attempt"] > 1:
                emit(run=e["run"], status="retrying", attempt=e["attempt"], node=e["node"])
            emit(**e)
            seen_attempts[e["run"]] = e["attempt"]

    stopping = False

    def stop(_signum, _frame):
        # The tasks that run stop their trainers (which save); the queued ones start none.
        nonlocal stopping
        if not stopping:
            stopping = True
            with open(stop_file, "w") as f:
                f.write(f"{os.getpid()}\n")

    signal.signal(signal.SIGINT, stop)
    signal.signal(signal.SIGTERM, stop)
    while pending:
        ready, _ = ray.wait(list(pending), num_returns=1, timeout=1.0)
        report_progress()
        for ref in ready:
            job = pending.pop(ref)
            try:
                r = ray.get(ref)
                if r["stopped"]:
                    stopped.append(job["key"])
                    emit(run=job["key"], status="stopped" if r.get("started", True) else "not_started", log=job["log"])
                else:
                    done.append(job["key"])
                    emit(run=job["key"], status="done", attempt=seen_attempts.get(job["key"], 1), node=r["node"])
            except ray.exceptions.RayTaskError as e:
                cause = getattr(e, "cause", None)
                failed.append(job["key"])
                msg = str(cause) if cause is not None else str(e).strip().splitlines()[-1]
                emit(run=job["key"], status="failed", log=job["log"], attempt=seen_attempts.get(job["key"]), error=msg)
            except ray.exceptions.RayError as e:
                failed.append(job["key"])
                emit(run=job["key"], status="failed", log=job["log"], error=str(e).strip().splitlines()[-1])
    if os.path.exists(stop_file):
        os.remove(stop_file)
    emit(summary={"done": done, "failed": failed, "stopped": stopped,
                  "retried": sorted(k for k, a in seen_attempts.items() if a > 1)})


if __name__ == "__main__":
    main()
