"""The optimizer comparison: command line, resume, the 3-primitive via-point task."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
import torch

from torchdmp.tasks import compare_optimizers as cmp
from torchdmp.tasks.viapoint3 import Viapoint3Config, Viapoint3Task, total_cost


def test_help_imports_no_torch_and_shows_defaults() -> None:
    code = (
        "import sys; from torchdmp.tasks.compare_optimizers import build_parser; "
        "h = build_parser().format_help(); print('torch' in sys.modules, '(default: 10)' in h)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["False", "True"]


@pytest.mark.parametrize(
    "argv", [["--seeds", "0"], ["--methods", "sgd"], ["--tasks", "viapoint", "viapoint"]]
)
def test_bad_values_exit_2(argv, tmp_path) -> None:
    with pytest.raises(SystemExit) as err:
        cmp.main([*argv, "--out", str(tmp_path)])
    assert err.value.code == 2


def test_a_run_resumes_and_gives_the_same_results(tmp_path, capsys) -> None:
    pytest.importorskip("matplotlib")
    argv = ["--out", str(tmp_path), "--tasks", "viapoint3", "--seeds", "2", "--n-updates", "2"]
    argv += ["--methods", "pi2-hierarchical", "pibb-cma", "cmaes", "adam", "--no-tensorboard"]
    argv += ["--no-progress"]
    assert cmp.main(argv) == 0
    first = json.loads((tmp_path / "results.json").read_text())
    capsys.readouterr()
    assert cmp.main(argv) == 0
    assert "resumed 6 sessions" in capsys.readouterr().err
    again = json.loads((tmp_path / "results.json").read_text())
    for name, m in first["tasks"]["viapoint3"]["methods"].items():
        assert again["tasks"]["viapoint3"]["methods"][name]["final_per_seed"] == m["final_per_seed"]
    assert (tmp_path / "viapoint3.png").exists()
    adam = first["tasks"]["viapoint3"]["methods"]["adam"]
    assert adam["rollouts"][1] == cmp.ADAM_ROLLOUTS_PER_STEP
    assert adam["rollouts"][-1] <= first["tasks"]["viapoint3"]["budget_rollouts"]


def test_viapoint3_cost_is_differentiable_and_its_evaluation_agrees() -> None:
    task = Viapoint3Task(Viapoint3Config())
    seq = task.make_sequence()
    loss = total_cost(seq, task.config)
    loss.backward()
    assert seq[0].goal.grad is not None and bool(torch.isfinite(seq[1].theta.grad).all())
    assert task.evaluate(seq)["total"] == pytest.approx(loss.item())
    imm, term = task.rollout_costs(seq)
    assert imm.shape[0] == 3 and imm.dim() == 2
    assert term is None


def test_viapoint3_config_is_validated() -> None:
    from torchdmp.exceptions import InvalidArgumentError

    with pytest.raises(InvalidArgumentError, match="via_times"):
        Viapoint3Config(via_times=(0.7, 0.3, 5.0))
