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
retrying | done | failed | stopped, "attempt", "node", "log", "error"}, then {"summary": {...}}.
SIGINT (ray.rs forwards its Ctrl-C) cancels every task: a cancelled task sends SIGTERM to its
study-task, whose trainer saves its checkpoint, and waits for it.
"""

import json
import os
import signal
import subprocess
import sys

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
    """Where the tasks report that they started (an attempt count per run)."""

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


def train_run(progress, exe, runs, key, threads, samples, log):
    """One run on this node (a Ray task)."""
    node = ray.util.get_node_ip_address()
    if not os.access(exe, os.X_OK):
        raise RunImpossible(
            f"node {node} has no intervene program at {exe}: put it at the same path on every node "
            "(on the shared filesystem, say)"
        )
    attempt = ray.get(progress.started.remote(key, node))
    cmd = [exe, "study-task", "--runs", runs, "--key", key, "--threads", str(threads)]
    if samples is not None:
        cmd += ["--samples", str(samples)]
    child = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                             text=True, start_new_session=True, preexec_fn=_die_with_parent)
    try:
        out, _ = child.communicate()
    except KeyboardInterrupt:
        # ray.cancel: one SIGTERM, which study-task forwards to the trainer (it saves and exits).
        child.send_signal(signal.SIGTERM)
        child.wait()
        raise
    if child.returncode != 0:
        tail = out.strip().splitlines()[-1] if out.strip() else f"exit status {child.returncode}"
        raise RunFailed(f"attempt {attempt} on {node}: {tail} (log: {log})")
    return {"node": node, "attempt": attempt}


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
    task = ray.remote(train_run)
    pending = {}
    for job in spec["jobs"]:
        ref = task.options(
            num_cpus=job["threads"],
            max_retries=spec["retries"],
            retry_exceptions=[RunFailed],
            name=f"intervene train {job['key']}",
        ).remote(progress, spec["exe"], spec["runs"], job["key"], job["threads"], spec["samples"], job["log"])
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
        nonlocal stopping
        if not stopping:
            stopping = True
            for ref in list(pending):
                ray.cancel(ref, force=False)

    signal.signal(signal.SIGINT, stop)
    signal.signal(signal.SIGTERM, stop)
    while pending:
        ready, _ = ray.wait(list(pending), num_returns=1, timeout=1.0)
        report_progress()
        for ref in ready:
            job = pending.pop(ref)
            try:
                r = ray.get(ref)
                done.append(job["key"])
                emit(run=job["key"], status="done", attempt=r["attempt"], node=r["node"])
            except (ray.exceptions.TaskCancelledError, ray.exceptions.RayTaskError) as e:
                cause = getattr(e, "cause", None)
                if stopping and (isinstance(e, ray.exceptions.TaskCancelledError) or isinstance(cause, KeyboardInterrupt)):
                    stopped.append(job["key"])
                    emit(run=job["key"], status="stopped", log=job["log"])
                else:
                    failed.append(job["key"])
                    msg = str(cause) if cause is not None else str(e).strip().splitlines()[-1]
                    emit(run=job["key"], status="failed", log=job["log"], attempt=seen_attempts.get(job["key"]), error=msg)
            except ray.exceptions.RayError as e:
                failed.append(job["key"])
                emit(run=job["key"], status="failed", log=job["log"], error=str(e).strip().splitlines()[-1])
    emit(summary={"done": done, "failed": failed, "stopped": stopped,
                  "retried": sorted(k for k, a in seen_attempts.items() if a > 1)})


if __name__ == "__main__":
    main()
