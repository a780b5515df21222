"""The session runner: resume only under the same settings, unreadable checkpoints named,
TensorBoard steps neither lost nor doubled across a SIGKILL, too-few-valid samples redrawn."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import textwrap

import pytest
import torch

from torchdmp.exceptions import CheckpointError, NonFiniteError
from torchdmp.tasks import reproduce_pick_and_place as rpp
from torchdmp.tasks import reproduce_viapoint as rvp
from torchdmp.tasks.pick_and_place import PickAndPlaceConfig
from torchdmp.tasks.runner import (
    CheckpointWriter,
    SessionSpec,
    figure_due,
    inspect_session,
    run_session,
    session_settings,
    settings_differences,
)
from torchdmp.tasks.viapoint import ViapointConfig, ViapointTask

SPEC = SessionSpec("hierarchical", seed=0, n_updates=3, n_rollouts=4, decay=0.95)


def test_resume_requires_the_whole_configuration(tmp_path) -> None:
    task = ViapointTask(ViapointConfig(n_updates=3, n_rollouts=4))
    first = run_session(task, SPEC, tmp_path)
    assert not first.resumed and len(first.history) == 4
    again = run_session(task, SPEC, tmp_path)  # same settings: loaded, not rerun
    assert again.resumed and again.resumed_from == 3 and again.history == first.history
    other = ViapointTask(
        ViapointConfig(n_updates=3, n_rollouts=4, viapoints=((0.1, 0.1), (0.9, 0.9)))
    )
    with pytest.raises(CheckpointError, match=r"viapoints: \[\[0.65, 0.75\]") as info:
        run_session(other, SPEC, tmp_path)
    assert "--restart" in str(info.value) and "--out" in str(info.value)
    with pytest.raises(CheckpointError, match=r"eliteness: 10\.0 → 5\.0"):
        run_session(task, SessionSpec("hierarchical", 0, 3, 4, 0.95, eliteness=5.0), tmp_path)
    status = inspect_session(tmp_path, session_settings(task.hparams(), SPEC))
    assert status is not None and status.updates == 3 and status.complete


def test_settings_differences_name_old_and_new() -> None:
    a = session_settings({"sigma_shape": 1.0, "n_basis": 10}, SPEC)
    b = session_settings({"sigma_shape": 0.2, "n_basis": 10, "extra": 1}, SPEC)
    assert settings_differences(a, b) == ["sigma_shape: 1.0 → 0.2", "extra: (none) → 1"]
    assert settings_differences(a, a) == []


@pytest.mark.parametrize(
    "damage",
    [b"", b"not a checkpoint", "truncate", "foreign"],
    ids=["empty", "garbage", "truncated", "foreign object"],
)
def test_unreadable_session_checkpoints_name_the_file(tmp_path, damage) -> None:
    task = ViapointTask(ViapointConfig(n_updates=1, n_rollouts=4))
    spec = SessionSpec("shape", 0, 1, 4, 0.95)
    run_session(task, spec, tmp_path)
    path = tmp_path / "checkpoint.pt"
    if damage == "truncate":
        path.write_bytes(path.read_bytes()[:-200])
    elif damage == "foreign":
        torch.save([1, 2, 3], path)
    else:
        path.write_bytes(damage)
    with pytest.raises(CheckpointError) as info:
        run_session(task, spec, tmp_path)
    assert str(path) in str(info.value) and "--restart" in str(info.value)


def test_stale_temporaries_of_a_session_are_removed(tmp_path) -> None:
    tmp_path.mkdir(exist_ok=True)
    stale = tmp_path / ".checkpoint.pt.0123456789abcdef.tmp"
    stale.write_bytes(b"half")
    run_session(
        ViapointTask(ViapointConfig(n_updates=1)), SessionSpec("shape", 0, 1, 8, 0.95), tmp_path
    )
    assert not stale.exists() and (tmp_path / "checkpoint.pt").exists()


class FlakyTask(ViapointTask):
    """Via-point costs with a fixed fraction of the roll-outs non-finite (drawn per sample)."""

    def __init__(self, config: ViapointConfig, nan_fraction: float) -> None:
        super().__init__(config)
        self.nan_fraction = nan_fraction
        self.gen = torch.Generator().manual_seed(5)

    def rollout_costs(self, sequence):
        imm, term = super().rollout_costs(sequence)
        bad = torch.rand(imm.shape[0], generator=self.gen) < self.nan_fraction
        return torch.where(bad[:, None, None], torch.nan, imm), term


def test_samples_with_too_few_valid_rollouts_are_redrawn(tmp_path) -> None:
    config = ViapointConfig(n_updates=6, n_rollouts=8)
    spec = SessionSpec("hierarchical", 0, 6, 8, 0.95)
    with pytest.warns(UserWarning, match="redrawn"):
        result = run_session(FlakyTask(config, 0.8), spec, tmp_path / "flaky")
    totals = torch.tensor([h["total"] for h in result.history])
    # every update was made from the valid roll-outs only: no NaN reached the policy
    assert len(totals) == 7 and bool(torch.isfinite(totals).all())
    assert all(bool(torch.isfinite(p).all()) for p in result.sequence.parameters())
    assert len(set(totals.tolist())) == 7  # and each of the six updates changed the policy
    with pytest.raises(NonFiniteError, match="samples in a row"):
        run_session(FlakyTask(config, 1.0), spec, tmp_path / "dead", max_retries=3)


INBATCH = textwrap.dedent(
    """
    import sys
    import torch
    from torchdmp.tasks.runner import SessionSpec, run_session
    from torchdmp.tasks.viapoint import ViapointConfig, ViapointTask, viapoint_costs

    class InBatch(ViapointTask):
        evaluate_in_batch = True

        def rollout_costs_with_evaluation(self, sequence):
            with torch.no_grad():
                imm = viapoint_costs(sequence(), self.config).immediate
            return imm[:-1], None, {"total": float(imm[-1].sum())}

        def evaluate(self, sequence):
            with torch.no_grad():
                return {"total": float(viapoint_costs(sequence(), self.config).immediate.sum())}

    out, in_batch, crash = sys.argv[1], sys.argv[2] == "1", sys.argv[3]
    cls = InBatch if in_batch else ViapointTask
    task = cls(ViapointConfig(n_updates=5, n_rollouts=4))
    run_session(task, SessionSpec("hierarchical", 0, 5, 4, 0.95), out + "/s",
                tensorboard_dir=out + "/tb", figure_every=0,
                crash_after=int(crash) if crash != "0" else None)
    """
)


def _scalars(folder) -> dict[str, list[tuple[int, float]]]:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(str(folder))
    acc.Reload()
    return {t: [(e.step, e.value) for e in acc.Scalars(t)] for t in acc.Tags()["scalars"]}


@pytest.mark.parametrize("in_batch", [False, True], ids=["evaluate", "evaluate-in-batch"])
def test_tensorboard_keeps_every_step_once_across_a_sigkill(tmp_path, in_batch: bool) -> None:
    def run(out, crash: int) -> subprocess.CompletedProcess:
        cmd = [sys.executable, "-c", INBATCH, str(out), "1" if in_batch else "0", str(crash)]
        return subprocess.run(cmd, capture_output=True, text=True, timeout=300)

    assert run(tmp_path / "ref", 0).returncode == 0
    assert run(tmp_path / "k", 2).returncode == -signal.SIGKILL
    assert run(tmp_path / "k", 2).returncode == -signal.SIGKILL  # killed again, later
    done = run(tmp_path / "k", 0)
    assert done.returncode == 0, done.stderr
    ref, resumed = _scalars(tmp_path / "ref" / "tb"), _scalars(tmp_path / "k" / "tb")
    assert [s for s, _ in ref["eval/total"]] == [0, 1, 2, 3, 4, 5]
    assert [s for s, _ in ref["rollouts/cost_mean"]] == [1, 2, 3, 4, 5]
    for tag in ("eval/total", "rollouts/cost_mean", "exploration/sigma_shape_dmp1"):
        assert [step for step, _ in resumed[tag]] == [step for step, _ in ref[tag]], tag
        values = [value for _, value in resumed[tag]]
        assert values == pytest.approx([value for _, value in ref[tag]]), tag


@pytest.mark.parametrize(
    ("n_updates", "every", "logged"),
    [
        (40, 10, [10, 20, 30, 40]),
        (25, 10, [10, 20, 25]),  # the last update always
        (3, 10, [3]),
        (3, 1, [1, 2, 3]),
        (40, 0, []),  # never
        (0, 10, []),  # no update: no figure
    ],
)
def test_figure_schedule_logs_every_n_updates_and_the_last(n_updates, every, logged) -> None:
    assert [u for u in range(n_updates + 1) if figure_due(u, n_updates, every)] == logged


def test_checkpoint_writer_writes_in_order_and_reraises_errors(tmp_path) -> None:
    writer = CheckpointWriter()
    for i in range(5):
        writer.write(tmp_path / "c.bin", bytes([i]) * 1000)
    writer.wait()
    assert (tmp_path / "c.bin").read_bytes() == bytes([4]) * 1000
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c.bin"]  # no temporaries
    (tmp_path / "file").write_text("not a folder")
    writer.write(tmp_path / "file" / "c.bin", b"x")
    with pytest.raises(OSError):
        writer.wait()
    writer.wait()  # the error is raised once


class FigureTask(ViapointTask):
    """A task with only the matplotlib figure (as pick-and-place)."""

    figure_image = None


@pytest.mark.parametrize("task_class", [ViapointTask, FigureTask], ids=["image", "figure"])
def test_policy_figures_are_logged_on_schedule(tmp_path, task_class) -> None:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    config = ViapointConfig(n_updates=5, n_rollouts=4)
    spec = SessionSpec("hierarchical", 0, 5, 4, 0.95)
    task = task_class(config)
    run_session(task, spec, tmp_path / "s", tensorboard_dir=tmp_path / "tb", figure_every=2)
    acc = EventAccumulator(str(tmp_path / "tb"), size_guidance={"images": 0})
    acc.Reload()
    images = acc.Images("policy")
    assert [e.step for e in images] == [2, 4, 5]
    assert {(e.width, e.height) for e in images} == {(450, 450)}
    assert [e.step for e in acc.Scalars("eval/total")] == [0, 1, 2, 3, 4, 5]


# ------------------------------------------------------------------ the reproductions' checks
def test_command_line_defaults_equal_the_configurations() -> None:
    v, p = ViapointConfig(), PickAndPlaceConfig()
    for key, value in rvp.DEFAULTS.items():
        assert getattr(v, key) == value, key
    for key, value in rpp.DEFAULTS.items():
        assert getattr(p, key) == value, key


@pytest.mark.parametrize(
    ("n_updates", "k", "holds"),
    [(0, 5, None), (1, 5, None), (2, 5, None), (3, 5, True), (12, 5, True), (3, 2, None)],
)
def test_convergence_is_defined_in_rollouts(n_updates: int, k: int, holds) -> None:
    import numpy as np

    curve = np.array([1.0] + [0.5] * n_updates)  # all the decrease in the first update
    check = rpp.convergence({"up-hierarchical": curve}, k)
    assert check["holds"] is holds
    if holds is None:
        assert "needs more than" in check["reason"]
    else:
        assert check["window_rollouts"] >= rpp.CONVERGENCE_ROLLOUTS
    slow = np.linspace(1.0, 0.5, 13)  # still falling at the end
    assert rpp.convergence({"x": slow}, 5)["holds"] is False


def test_compare_of_a_run_without_updates_judges_nothing() -> None:
    entry = {
        "learning_curves": [[1.0]],
        "features": {f: [[0.0]] for f in ("F1", "F2", "F3")},
        "components": {c: [0.0, 0.5] for c in rpp.COMPONENTS},
        "final_total": {"mean": 1.0, "std": 0.0},
    }
    checks = rpp.compare({"up-hierarchical": entry}, 5)
    assert checks and all(c["holds"] is None for c in checks.values())
    json.dumps(checks)


SPARSE = textwrap.dedent(
    """
    import sys
    from torchdmp.tasks.runner import SessionSpec, run_session
    from torchdmp.tasks.viapoint import ViapointConfig, ViapointTask

    out, every, crash = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
    task = ViapointTask(ViapointConfig(n_updates=5, n_rollouts=4))
    run_session(task, SessionSpec("hierarchical", 0, 5, 4, 0.95), out + "/s",
                tensorboard_dir=out + "/tb", figure_every=0, checkpoint_every=every,
                crash_after=crash or None)
    """
)


def test_sparse_checkpoints_resume_to_the_same_bits_and_events(tmp_path) -> None:
    """Checkpoints every 2 updates: a run killed after update 3 resumes from update 2 and
    recomputes update 3 to the same history, parameters and TensorBoard steps."""

    def run(out, every: int, crash: int) -> subprocess.CompletedProcess:
        cmd = [sys.executable, "-c", SPARSE, str(out), str(every), str(crash)]
        return subprocess.run(cmd, capture_output=True, text=True, timeout=300)

    assert run(tmp_path / "ref", 1, 0).returncode == 0
    assert run(tmp_path / "k", 2, 3).returncode == -signal.SIGKILL
    status = inspect_session(
        tmp_path / "k" / "s",
        session_settings(ViapointConfig(n_updates=5, n_rollouts=4).to_dict(), SPEC5),
    )
    assert status is not None and status.updates == 2 and not status.complete
    done = run(tmp_path / "k", 2, 0)
    assert done.returncode == 0, done.stderr
    ref = torch.load(tmp_path / "ref" / "s" / "checkpoint.pt", weights_only=False)
    resumed = torch.load(tmp_path / "k" / "s" / "checkpoint.pt", weights_only=False)
    assert resumed["history"] == ref["history"]
    for name, value in ref["sequence"].items():
        assert torch.equal(resumed["sequence"][name], value), name
    ref_tb, resumed_tb = _scalars(tmp_path / "ref" / "tb"), _scalars(tmp_path / "k" / "tb")
    assert [s for s, _ in resumed_tb["eval/total"]] == [s for s, _ in ref_tb["eval/total"]]


SPEC5 = SessionSpec("hierarchical", seed=0, n_updates=5, n_rollouts=4, decay=0.95)


def test_checkpoint_every_must_be_a_positive_integer(tmp_path) -> None:
    from torchdmp.exceptions import InvalidArgumentError

    task = ViapointTask(ViapointConfig(n_updates=1, n_rollouts=4))
    for bad in (0, -1, 1.5, True):
        with pytest.raises(InvalidArgumentError, match="checkpoint_every"):
            run_session(task, SPEC, tmp_path, checkpoint_every=bad)
