"""The via-point task (section IV): costs by hand, the reproduction end to end, resume."""

from __future__ import annotations

import json
import signal
import subprocess
import sys

import pytest
import torch

from torchdmp import Rollout, SequenceRollout
from torchdmp.exceptions import InvalidArgumentError
from torchdmp.tasks import reproduce_viapoint
from torchdmp.tasks.viapoint import (
    PathFigure,
    ViapointConfig,
    ViapointTask,
    initial_cost,
    make_sequence,
    viapoint_costs,
)

F64 = torch.float64


def crafted_rollout(config: ViapointConfig) -> SequenceRollout:
    """Two straight constant-velocity segments: x(t) = p + v t, easy to cost by hand."""
    n = round(config.duration / config.dt)
    t = torch.arange(n, dtype=F64) * config.dt
    prims = []
    for p, v in (((0.5, 0.5, 0.0), (0.2, 0.1, 0.0)), ((0.7, 0.6, 0.0), (-0.1, 0.3, 0.2))):
        p, v = torch.tensor(p, dtype=F64), torch.tensor(v, dtype=F64)
        pos = (p + v * t[:, None])[None]  # (1, T, 3)
        vel = v.expand(1, n, 3)
        zeros = torch.zeros(1, n, 3, dtype=F64)
        prims.append(Rollout(t, pos, vel, zeros, t, t[:, None], t[:, None], zeros))
    path = torch.cat([pr.positions for pr in prims], 1)
    return SequenceRollout(tuple(prims), torch.cat([t, t + 1]), path, path, path, (0, n))


def test_cost_components_by_hand() -> None:
    config = ViapointConfig()
    costs = viapoint_costs(crafted_rollout(config), config)
    # DMP 1 at t = 0.7: x = (0.5 + 0.14, 0.5 + 0.07) = (0.64, 0.57); via-point (0.65, 0.75)
    d1 = ((0.64 - 0.65) ** 2 + (0.57 - 0.75) ** 2) ** 0.5
    # DMP 2 at t = 0.3: x = (0.7 - 0.03, 0.6 + 0.09) = (0.67, 0.69); via-point (0.55, 0.85)
    d2 = ((0.67 - 0.55) ** 2 + (0.69 - 0.85) ** 2) ** 0.5
    assert costs.viapoint[0, 0, 70].item() == pytest.approx(1e3 * d1, rel=1e-12)
    assert costs.viapoint[0, 1, 30].item() == pytest.approx(1e3 * d2, rel=1e-12)
    assert costs.viapoint[0, 0].sum().item() == pytest.approx(1e3 * d1, rel=1e-12)  # one sample
    # |ẋ|² at each of the 100 samples: 0.05 and 0.14 (z counts for velocity)
    assert costs.velocity[0, 0].sum().item() == pytest.approx(100 * 0.05, rel=1e-12)
    assert costs.velocity[0, 1].sum().item() == pytest.approx(100 * 0.14, rel=1e-12)
    total = costs.totals()["total"].item()
    assert total == pytest.approx(1e3 * (d1 + d2) + 5 + 14, rel=1e-12)


def test_initial_policy_is_two_minimum_jerk_lines_costing_about_191() -> None:
    config = ViapointConfig()
    seq = make_sequence(config)
    out = seq()
    for d, (a, b) in enumerate(((config.start, config.subgoal), (config.subgoal, config.end))):
        x = out[d].positions.detach()
        a, b = torch.tensor(a, dtype=F64), torch.tensor(b, dtype=F64)
        # on the straight line from a to b (within 1 mm), with the speed peaking mid-way
        direction = (b - a) / (b - a).norm()
        rel = x - a
        off_line = rel - (rel @ direction)[:, None] * direction
        assert off_line.norm(dim=-1).max() < 1e-3
        speed = out[d].velocities.norm(dim=-1)
        assert 0.4 <= out[d].time[speed.argmax()].item() <= 0.6
    assert initial_cost(config) == pytest.approx(191.0, rel=0.03)


@pytest.mark.parametrize(
    ("change", "word"),
    [
        ({"strategy": "random"}, "strategy"),
        ({"via_times": (1.5, 0.3)}, "via_times"),
        ({"via_times": (0.7, -0.1)}, "via_times"),
        ({"n_rollouts": 1}, "n_rollouts"),
        ({"viapoints": ((0.65, 0.75, 0.1), (0.55, 0.85))}, "viapoints"),
        ({"start": (0.1, 0.2)}, "start"),
    ],
)
def test_bad_configuration_is_refused(change: dict, word: str) -> None:
    with pytest.raises(InvalidArgumentError, match=word):
        ViapointConfig().replace(**change)


def test_cli_refuses_bad_input(tmp_path, capsys) -> None:
    def refused(*args: str) -> str:
        with pytest.raises(SystemExit) as info:
            reproduce_viapoint.main(["--out", str(tmp_path / "out"), *args])
        assert info.value.code == 2
        return capsys.readouterr().err

    assert "invalid choice: 'bogus'" in refused("--strategies", "bogus")
    assert "argument --rollouts" in refused("--rollouts", "1")
    assert "via_times" in refused("--via-times", "0.7", "0.995")
    assert "argument --viapoints" in refused("--viapoints", "0.1,0.2", "0.3")
    assert "argument --viapoints" in refused("--viapoints", "a,b", "0.3,0.4")
    assert not (tmp_path / "out").exists()


def test_short_reproduction_writes_valid_results(tmp_path) -> None:
    out = tmp_path / "run"
    code = reproduce_viapoint.main(
        [
            "--out",
            str(out),
            "--updates",
            "3",
            "--seeds",
            "0",
            "--no-progress",
            "--figure-every",
            "2",
        ]
    )
    assert code == 0
    results = json.loads((out / "results.json").read_text())
    assert set(results["strategies"]) == {"shape", "goal", "greedy", "hierarchical"}
    for name, r in results["strategies"].items():
        assert len(r["learning_curves"]) == 1 and len(r["learning_curves"][0]) == 4
        assert r["learning_curves"][0][0] == pytest.approx(results["initial"]["total"])
        assert r["final_total"]["mean"] == pytest.approx(r["learning_curves"][0][-1])
        assert len(r["subgoal"][0]) == 3
        if name == "shape":  # the subgoal is not learned
            assert r["subgoal"][0] == pytest.approx(list(ViapointConfig().subgoal))
    assert results["paper"]["hierarchical"] == 40.0
    for png in ("paths.png", "costs.png", "learning_curves.png"):
        assert (out / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    for name in results["strategies"]:
        acc = EventAccumulator(str(out / "tensorboard" / name / "seed0"))
        acc.Reload()
        totals = [e.value for e in acc.Scalars("eval/total")]
        assert totals == pytest.approx(results["strategies"][name]["learning_curves"][0], rel=1e-6)
        for tag in (
            "rollouts/cost_mean",
            "pi2/effective_sample_size_dmp1",
            "exploration/sigma_shape_dmp1",
        ):
            assert [e.step for e in acc.Scalars(tag)] == [1, 2, 3], tag
        assert len(acc.Scalars("eval/viapoint_dmp2")) == 4  # initial policy included
        sigma = [e.value for e in acc.Scalars("exploration/sigma_goal_dmp1")]
        expected = [0.0] * 3 if name == "shape" else [0.02, 0.02 * 0.95, 0.02 * 0.95**2]
        assert sigma == pytest.approx(expected, rel=1e-6)
        assert [e.step for e in acc.Images("policy")] == [2, 3]  # every 2 and the last


def _run(out, *extra) -> subprocess.CompletedProcess:
    cmd = [
        sys.executable,
        "-m",
        "torchdmp.tasks.reproduce_viapoint",
        "--out",
        str(out),
        "--updates",
        "6",
        "--seeds",
        "0",
        "1",
        "--strategies",
        "greedy",
        "hierarchical",
        "--no-progress",
        "--figure-every",
        "0",
        *extra,
    ]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=300)


def test_killed_run_resumes_to_identical_results(tmp_path) -> None:
    reference = _run(tmp_path / "uninterrupted")
    assert reference.returncode == 0, reference.stderr
    killed = _run(tmp_path / "killed", "--crash-after", "4")
    assert killed.returncode == -signal.SIGKILL
    assert not (tmp_path / "killed" / "results.json").exists()
    resumed = _run(tmp_path / "killed")
    assert resumed.returncode == 0, resumed.stderr
    a = json.loads((tmp_path / "uninterrupted" / "results.json").read_text())
    b = json.loads((tmp_path / "killed" / "results.json").read_text())
    assert a["strategies"] == b["strategies"]
    # no temporary files left behind by the atomic writes
    assert not list((tmp_path / "killed").rglob("*.tmp"))


def test_path_figure_depends_only_on_its_path() -> None:
    """The blitted images: the same path gives the same pixels whatever came before, and a
    path leaving the axes gets wider axes (a new background)."""
    config = ViapointConfig()
    task = ViapointTask(config)
    initial = make_sequence(config)().positions.detach()
    moved = initial.clone()
    moved[:, 0] += 0.3  # beyond the initial axes
    first = PathFigure(config, initial)
    a = first.render(initial, "a")
    assert a.shape == (450, 450, 3) and a.dtype.name == "uint8"
    b = first.render(moved, "b")
    assert first.limits(moved)[1] > first.limits(initial)[1] >= float(initial[:, 0].max())
    assert len(first._backgrounds) == 2
    assert (first.render(initial, "a") == a).all()  # from the kept background
    assert (PathFigure(config, initial).render(moved, "b") == b).all()  # as a fresh figure
    assert not (first.render(initial, "other title") == a).all()
    sequence = make_sequence(config)
    assert (task.figure_image(sequence, "a") == a).all()


def test_parallel_workers_give_the_results_of_one_process(tmp_path) -> None:
    """--jobs 2 (forked workers) and --jobs 1: the same results.json byte for byte and the
    same TensorBoard scalars and image steps."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    runs = {}
    for jobs in ("1", "2"):
        out = tmp_path / f"jobs{jobs}"
        res = _run(out, "--jobs", jobs, "--updates", "3", "--figure-every", "2")
        assert res.returncode == 0, res.stderr
        runs[jobs] = out
    assert (runs["1"] / "results.json").read_bytes() == (runs["2"] / "results.json").read_bytes()
    for name in ("greedy", "hierarchical"):
        for seed in (0, 1):
            accs = []
            for out in runs.values():
                acc = EventAccumulator(str(out / "tensorboard" / name / f"seed{seed}"))
                acc.Reload()
                accs.append(acc)
            tags = accs[0].Tags()["scalars"]
            assert tags == accs[1].Tags()["scalars"] and "eval/total" in tags
            for tag in tags:
                a, b = ([(e.step, e.value) for e in acc.Scalars(tag)] for acc in accs)
                assert a == b, tag
            assert [e.step for e in accs[1].Images("policy")] == [2, 3]


def test_jobs_must_be_positive(tmp_path, capsys) -> None:
    with pytest.raises(SystemExit) as exc:
        reproduce_viapoint.main(["--out", str(tmp_path / "out"), "--jobs", "0"])
    assert exc.value.code == 2 and "--jobs" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_evaluate_gives_each_batched_policy_its_own_control_cost() -> None:
    """θ batched (N, n_dims, B): the control cost is each policy's ½ r |θ_b|², not the
    batch's sum; member b equals the evaluation of policy b alone."""
    from torchdmp.tasks.viapoint import ViapointConfig, evaluate, make_sequence

    config = ViapointConfig()
    seq = make_sequence(config)
    thetas = [p.theta.detach().clone() for p in seq.primitives]
    scales = torch.tensor([0.0, 1.0, 3.0], dtype=thetas[0].dtype)
    singles = []
    for s in scales.tolist():
        for p, th in zip(seq.primitives, thetas, strict=True):
            p.theta.data = s * th
        singles.append(evaluate(seq, config)[1].totals())
    for p, th in zip(seq.primitives, thetas, strict=True):
        p.theta.data = scales[:, None, None] * th
    batched = evaluate(seq, config)[1].totals()
    for b, single in enumerate(singles):
        for name in ("control", "total"):
            torch.testing.assert_close(batched[name][b], single[name], rtol=1e-12, atol=1e-12)
