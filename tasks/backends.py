"""Where the learning sessions of a reproduction run: in this process, a local process pool, or
a Ray cluster.

Every backend runs the same function on the same picklable session descriptions, and a
session writes its own checkpoint and TensorBoard files (see :mod:`torchdmp.tasks.runner`),
so results, checkpoints and resume do not depend on the backend:

* ``jobs == 1``, ``backend="local"``: one session after the other in this process;
* ``backend="local"``: a pool of ``jobs`` worker processes (spawned, dying with this one);
* ``backend="ray"``: each session is one Ray task (``num_cpus=1``) on the cluster at
  ``address``, or on a Ray instance started here with ``jobs`` CPUs when ``address`` is None.
  The sessions write to the output folder themselves, so on a cluster of several machines it
  must be a file system that every node mounts at the same path.

Each backend reports every completed update as it happens (``on_update``), from the workers
through a queue, so that a progress bar moves during long sessions.
"""

from __future__ import annotations

import queue as queue_mod
import time
from collections.abc import Callable, Sequence
from typing import Any, TypeVar

S = TypeVar("S")
R = TypeVar("R")

BACKENDS = ("local", "ray")

#: seconds between two looks at the workers' progress messages
POLL_SECONDS = 0.2


class Job:
    """A session function with its worker set-up, picklable for worker processes.

    ``run(session, on_update=callback)`` runs one session and returns its result;
    ``setup(*setup_args)`` prepares a worker process (called once per process, before its
    first session; also for Ray workers).
    """

    def __init__(
        self,
        run: Callable[..., Any],
        setup: Callable[..., None] | None = None,
        setup_args: tuple = (),
    ) -> None:
        self.run = run
        self.setup = setup
        self.setup_args = setup_args


_SET_UP = False


def _in_worker(job: Job, session: Any, messages: Any) -> Any:
    """Run one session in a worker, sending a message per completed update."""
    global _SET_UP
    if not _SET_UP and job.setup is not None:
        job.setup(*job.setup_args)
    _SET_UP = True

    def on_update(n: int = 1) -> None:
        messages.put(n)

    return job.run(session, on_update=on_update)


def _drain(messages: Any, on_update: Callable[[int], None]) -> None:
    while True:
        try:
            n = messages.get_nowait()
        except (queue_mod.Empty, EOFError, OSError):
            return
        except Exception as err:  # ray.util.queue.Empty is its own class
            if type(err).__name__ == "Empty":
                return
            raise
        on_update(n)


def run_all(
    plan: Sequence[S],
    job: Job,
    *,
    jobs: int,
    on_update: Callable[[int], None],
    backend: str = "local",
    address: str | None = None,
) -> list[R]:
    """Run ``job`` on every session of ``plan``; the results in the plan's order.

    Args:
        plan: picklable session descriptions.
        job: the session function and its worker set-up.
        jobs: worker processes (local), or CPUs of a Ray instance started here.
        on_update: called in this process with the number of updates completed, as they
            complete.
        backend: ``"local"`` or ``"ray"``.
        address: a running Ray cluster's address (``ray://host:10001`` or ``host:6379``);
            None starts Ray here.
    """
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
    if backend == "ray":
        return _run_ray(plan, job, jobs=jobs, on_update=on_update, address=address)
    if jobs == 1 or len(plan) <= 1:
        return [job.run(s, on_update=on_update) for s in plan]
    return _run_pool(plan, job, jobs=jobs, on_update=on_update)


def _run_pool(
    plan: Sequence[S], job: Job, *, jobs: int, on_update: Callable[[int], None]
) -> list[R]:
    import multiprocessing as mp
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

    context = mp.get_context("spawn")
    with (
        context.Manager() as manager,
        ProcessPoolExecutor(min(jobs, len(plan)), mp_context=context) as pool,
    ):
        messages = manager.Queue()
        futures = [pool.submit(_in_worker, job, s, messages) for s in plan]
        pending = set(futures)
        while pending:
            done, pending = wait(pending, timeout=POLL_SECONDS, return_when=FIRST_COMPLETED)
            _drain(messages, on_update)
            for future in done:
                future.result()  # raise a worker's error at once
        _drain(messages, on_update)
        return [f.result() for f in futures]


def ray_available() -> bool:
    """True if Ray can be imported."""
    try:
        import ray  # noqa: F401
    except ImportError:
        return False
    return True


def _run_ray(
    plan: Sequence[S],
    job: Job,
    *,
    jobs: int,
    on_update: Callable[[int], None],
    address: str | None,
) -> list[R]:
    import ray
    from ray.util.queue import Queue

    started_here = not ray.is_initialized()
    if started_here:
        options: dict[str, Any] = {"include_dashboard": False, "logging_level": "ERROR"}
        if address is None:
            options["num_cpus"] = jobs
        else:
            options["address"] = address
        ray.init(**options)
    try:
        messages = Queue()
        remote = ray.remote(num_cpus=1, max_retries=0)(_in_worker)
        refs = [remote.remote(job, s, messages) for s in plan]
        pending = list(refs)
        while pending:
            done, pending = ray.wait(pending, num_returns=len(pending), timeout=POLL_SECONDS)
            _drain(messages, on_update)
            for ref in done:
                ray.get(ref)  # raise a task's error at once
        time.sleep(POLL_SECONDS)  # the last messages may still be on their way
        _drain(messages, on_update)
        return ray.get(refs)
    finally:
        if started_here:
            ray.shutdown()
