"""The session backends: the same results in the plan's order, progress per update, errors
raised, from this process, a local process pool and a local Ray instance."""

from __future__ import annotations

import os

import pytest

from torchdmp.tasks import backends


def counting_session(session: int, on_update) -> tuple[int, int]:
    """A stand-in session: ``session`` updates, each reported; returns (session, pid)."""
    for _ in range(session):
        on_update(1)
    return session * session, os.getpid()


def failing_session(session: int, on_update) -> None:
    raise ArithmeticError(f"session {session} failed")


def test_in_process_and_pool_give_the_same_results_in_plan_order() -> None:
    plan = [3, 1, 4, 1, 5]
    seen: list[int] = []
    here = backends.run_all(plan, backends.Job(counting_session), jobs=1, on_update=seen.append)
    assert [r[0] for r in here] == [9, 1, 16, 1, 25] and sum(seen) == sum(plan)
    assert {r[1] for r in here} == {os.getpid()}
    seen.clear()
    pooled = backends.run_all(plan, backends.Job(counting_session), jobs=2, on_update=seen.append)
    assert [r[0] for r in pooled] == [9, 1, 16, 1, 25]
    assert sum(seen) == sum(plan)  # every update reported, from the workers
    assert os.getpid() not in {r[1] for r in pooled}


def test_a_worker_error_reaches_the_caller() -> None:
    with pytest.raises(ArithmeticError, match=r"session [23] failed"):
        backends.run_all([2, 3], backends.Job(failing_session), jobs=2, on_update=print)
    with pytest.raises(ValueError, match="backend must be one of"):
        backends.run_all(
            [1], backends.Job(counting_session), jobs=1, on_update=print, backend="dask"
        )


def test_ray_gives_the_same_results_and_reports_every_update() -> None:
    pytest.importorskip("ray")

    def session(n: int, on_update) -> tuple[int, int]:  # pickled by value for Ray
        for _ in range(n):
            on_update(1)
        return n * n, os.getpid()

    plan = [3, 1, 4]
    seen: list[int] = []
    out = backends.run_all(
        plan, backends.Job(session), jobs=2, on_update=seen.append, backend="ray"
    )
    assert [r[0] for r in out] == [9, 1, 16] and sum(seen) == sum(plan)
    assert os.getpid() not in {r[1] for r in out}
