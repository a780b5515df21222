"""The gymnasium environments: registered, checked by gymnasium, rewards equal the tasks' own
costs (computed independently through the task code), vector = single, and the gym extra's
import error."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

gymnasium = pytest.importorskip("gymnasium")

from gymnasium.utils.env_checker import check_env  # noqa: E402
from gymnasium.vector import AutoresetMode  # noqa: E402

import torchdmp.envs  # noqa: E402  (registers the ids)
from torchdmp.exceptions import InvalidArgumentError  # noqa: E402
from torchdmp.tasks import viapoint as vp  # noqa: E402

# gymnasium's checker notes the constant observation box and the action box in the task's
# scale (not [-1, 1]): both by design (see torchdmp.envs._base)
pytestmark = [
    pytest.mark.filterwarnings("ignore:.*maximum and minimum values are equal:UserWarning"),
    pytest.mark.filterwarnings("ignore:.*symmetric and normalized space:UserWarning"),
]

#: rewards of the batched roll-out against one-at-a-time (the same float64 products, up to
#: summation order)
VECTOR_RTOL = 1e-10


def random_actions(env, n: int, seed: int, spread: float = 1.0) -> np.ndarray:
    """(n, size) initial policy + spread · σ · N(0, 1), inside the action box."""
    rng = np.random.default_rng(seed)
    base, scale = env.initial_action, env.action_scale
    return base + spread * scale * rng.standard_normal((n, base.size))


def viapoint_reference_cost(action: np.ndarray, config: vp.ViapointConfig) -> float:
    """The task's own total for an action, with the action's layout written out by hand:
    θ₁ (3 × 10), g₁ (3), θ₂ (3 × 10)."""
    seq = vp.make_sequence(config)
    a = torch.as_tensor(action, dtype=torch.float64)
    with torch.no_grad():
        seq[0].theta.copy_(a[:30].reshape(3, 10))
        seq[0].goal.copy_(a[30:33])
        seq[1].theta.copy_(a[33:63].reshape(3, 10))
    return vp.ViapointTask(config).evaluate(seq)["total"]


def test_viapoint_env_passes_gymnasiums_checker() -> None:
    env = gymnasium.make("torchdmp/ViaPoint-v0")
    check_env(env.unwrapped, skip_render_check=True)
    assert env.action_space.shape == (63,)
    assert env.unwrapped.layout.slices == {
        "theta_1": slice(0, 30),
        "goal_1": slice(30, 33),
        "theta_2": slice(33, 63),
    }
    # the box: initial policy ± 10 σ (σ = 1 for θ, 0.02 m for g₁)
    half = (env.action_space.high - env.action_space.low) / 2
    np.testing.assert_allclose(half[:30], 10.0)
    np.testing.assert_allclose(half[30:33], 0.2)
    obs, info = env.reset(seed=0)
    np.testing.assert_array_equal(obs, [0.65, 0.75, 0.55, 0.85])
    assert info == {}


def test_viapoint_reward_is_minus_the_tasks_cost() -> None:
    env = gymnasium.make("torchdmp/ViaPoint-v0")
    env.reset(seed=0)
    config = vp.ViapointConfig()
    # the initial policy: the reproduction's initial cost
    _, reward, terminated, truncated, info = env.step(env.unwrapped.initial_action)
    assert terminated and not truncated
    assert reward == pytest.approx(-vp.initial_cost(config), rel=1e-12)
    assert reward == pytest.approx(-193.1, abs=0.05)  # the README's initial total
    for action in random_actions(env.unwrapped, 3, seed=1):
        _, reward, _, _, info = env.step(action)
        reference = viapoint_reference_cost(action, config)
        assert reward == pytest.approx(-reference, rel=1e-12)
        parts = sum(info[k].sum() for k in ("viapoint", "velocity", "control"))
        assert info["cost"] == pytest.approx(parts, rel=1e-12)
        assert info["viapoint"].shape == (2,)


def test_viapoint_vector_env_equals_the_single_env() -> None:
    venv = gymnasium.make_vec(
        "torchdmp/ViaPoint-v0", num_envs=8, vectorization_mode="vector_entry_point"
    )
    assert isinstance(venv, torchdmp.envs.ViaPointVectorEnv)
    assert venv.num_envs == 8 and venv.action_space.shape == (8, 63)
    assert venv.observation_space.shape == (8, 4)
    assert venv.metadata["autoreset_mode"] is AutoresetMode.SAME_STEP
    single = gymnasium.make("torchdmp/ViaPoint-v0")
    single.reset(seed=0)
    obs, _ = venv.reset(seed=0)
    actions = random_actions(single.unwrapped, 8, seed=2, spread=3.0)
    for _ in range(2):  # same-step autoreset: step again at once
        obs, rewards, terminated, truncated, info = venv.step(actions)
        assert terminated.all() and not truncated.any()
        np.testing.assert_array_equal(obs, np.tile([0.65, 0.75, 0.55, 0.85], (8, 1)))
        expected = [single.step(a)[1] for a in actions]
        np.testing.assert_allclose(rewards, expected, rtol=VECTOR_RTOL)
        assert info["viapoint"].shape == (8, 2) and info["_viapoint"].all()
        np.testing.assert_allclose(info["final_info"]["cost"], -rewards, rtol=1e-15)


def test_env_settings_and_bad_actions() -> None:
    env = gymnasium.make("torchdmp/ViaPoint-v0", viapoints=((0.6, 0.7), (0.5, 0.9)))
    obs, _ = env.reset()
    np.testing.assert_array_equal(obs, [0.6, 0.7, 0.5, 0.9])
    config = vp.ViapointConfig(viapoints=((0.6, 0.7), (0.5, 0.9)))
    _, reward, *_ = env.step(env.unwrapped.initial_action)
    assert reward == pytest.approx(-vp.initial_cost(config), rel=1e-12)
    with pytest.raises(InvalidArgumentError, match="action must have shape"):
        env.step(np.zeros(5))
    with pytest.raises(InvalidArgumentError, match="action contains NaN"):
        env.step(np.full(63, np.nan))
    with pytest.raises(InvalidArgumentError, match="unknown setting"):
        torchdmp.envs.ViaPointEnv(no_such_setting=1)
    with pytest.raises(InvalidArgumentError, match="bound_sigmas"):
        torchdmp.envs.ViaPointEnv(bound_sigmas=0.0)
    with pytest.raises(InvalidArgumentError, match="num_envs"):
        torchdmp.envs.ViaPointVectorEnv(num_envs=0)
    # learn_end appends g₂
    assert torchdmp.envs.ViaPointEnv(learn_end=True).layout.size == 66


@pytest.fixture(scope="module")
def pick_and_place_envs():
    single = gymnasium.make("torchdmp/PickAndPlace-v0", direction="down", nthread=2)
    venv = gymnasium.make_vec(
        "torchdmp/PickAndPlace-v0",
        num_envs=2,
        vectorization_mode="vector_entry_point",
        direction="down",
        nthread=2,
    )
    return single, venv


@pytest.mark.slow
def test_pick_and_place_env_passes_gymnasiums_checker(pick_and_place_envs) -> None:
    single, _ = pick_and_place_envs
    check_env(single.unwrapped, skip_render_check=True)
    assert single.unwrapped.config.direction == "down"
    assert single.action_space.shape == (126,)  # θ₁, g₁, θ₂, g₂ in x, y, z only
    obs, _ = single.reset()
    geometry = single.unwrapped.backend.world.geometry
    assert obs[3] == geometry.target_top < geometry.source_top  # down: the lower shelf


@pytest.mark.slow
def test_pick_and_place_rewards_equal_the_task_and_the_vector_env(pick_and_place_envs) -> None:
    from torchdmp.tasks.pick_and_place import PickAndPlaceConfig, PickAndPlaceTask

    single, venv = pick_and_place_envs
    env = single.unwrapped
    actions = random_actions(env, 2, seed=3, spread=0.5)
    actions[0] = env.initial_action
    venv.reset(seed=0)
    _, rewards, terminated, _, info = venv.step(actions)
    assert terminated.all() and info["placed"].dtype == bool
    single.reset(seed=0)
    singles = [single.step(a) for a in actions]
    np.testing.assert_allclose(rewards, [s[1] for s in singles], rtol=VECTOR_RTOL)
    # an independent reference: the reproduction's evaluation of the initial policy
    task = PickAndPlaceTask(PickAndPlaceConfig(direction="down"), env.backend.world)
    reference = task.evaluate(task.make_sequence())["total"]
    assert singles[0][1] == pytest.approx(-reference, rel=1e-12)
    assert singles[0][4]["placed"] is True


def test_core_does_not_import_gymnasium_and_envs_names_the_extra() -> None:
    code = (
        "import sys\n"
        "import torchdmp, torchdmp.dmp, torchdmp.pi2, torchdmp.layout\n"
        "import torchdmp.tasks.viapoint\n"
        "assert 'gymnasium' not in sys.modules, 'the core imported gymnasium'\n"
        "sys.modules['gymnasium'] = None  # as if it were not installed\n"
        "try:\n"
        "    import torchdmp.envs\n"
        "except ImportError as err:\n"
        "    print(err)\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True
    )
    assert "pip install torchdmp[gym]" in out.stdout


GYM_EXAMPLE = Path(__file__).resolve().parents[1] / "scripts" / "gym_example.py"


def run_example(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, str(GYM_EXAMPLE), *args], capture_output=True, text=True, timeout=300
    )


def test_gym_example_help_and_bad_values() -> None:
    start = time.perf_counter()
    res = run_example("--help")
    assert res.returncode == 0 and "--generations" in res.stdout
    assert time.perf_counter() - start < 5.0  # no torch, gymnasium or cmaes for --help
    for bad in (["--generations", "0"], ["--popsize", "1"], ["--sigma", "-1"], ["--env", "x"]):
        res = run_example(*bad)
        assert res.returncode == 2, (bad, res.stderr)
        assert bad[0] in res.stderr


def test_gym_example_runs_cmaes_on_the_vector_env(tmp_path) -> None:
    pytest.importorskip("cmaes")
    out = tmp_path / "curve.json"
    res = run_example("--generations", "4", "--popsize", "6", "--out", str(out))
    assert res.returncode == 0, res.stderr
    result = json.loads(out.read_text())
    assert [row["generation"] for row in result["curve"]] == [0, 1, 2, 3]
    assert result["population"] == 6 and result["n_parameters"] == 63
    # generation 0's mean is the initial policy: the task's own initial cost
    assert result["initial_cost"] == pytest.approx(vp.initial_cost(), rel=1e-12)
    assert result["best_cost"] == min(row["best"] for row in result["curve"])
