"""The PI2 optimizer: strategies, hand-computed goal weights, learning, state, misuse."""

from __future__ import annotations

import io
import subprocess
import sys

import numpy as np
import pytest
import torch

import torchdmp.pi2
from torchdmp import DMP, PI2, DMPSequence
from torchdmp import pi2_updates as upd
from torchdmp.exceptions import ExplorationError, InvalidArgumentError, NonFiniteError

F64 = torch.float64


def three_primitives() -> DMPSequence:
    goals = [[0.3, 0.1], [0.6, 0.4], [1.0, 0.0]]
    return DMPSequence(
        [DMP(2, 4, duration=0.2, start=[0.0, 0.0], goal=g, dtype=F64) for g in goals]
    )


def crafted_costs(k: int, t: int) -> tuple[torch.Tensor, torch.Tensor]:
    rng = np.random.default_rng(7)
    imm = torch.from_numpy(rng.uniform(0.0, 1.0, (k, 3, t)))
    term = torch.from_numpy(rng.uniform(0.0, 5.0, (k, 3)))
    return imm, term


def hand_eliteness(s: np.ndarray, h: float = 10.0) -> np.ndarray:
    e = np.exp(-h * (s - s.min()) / (s.max() - s.min()))
    return e / e.sum()


@pytest.mark.filterwarnings("ignore:strategy 'greedy'")  # greedy without shape noise
@pytest.mark.parametrize("strategy", ["hierarchical", "greedy"])
def test_goal_weights_follow_eq_14_and_eq_20_21(strategy: str) -> None:
    seq = three_primitives()
    k = 6
    opt = PI2(seq.pi2_groups(0.0, 0.05), n_rollouts=k, strategy=strategy, seed=0)
    goals_before = [p.goal.detach().clone() for p in seq.primitives]
    with opt.explore() as noise:
        seq()
    t = seq[0].n_samples
    imm, term = crafted_costs(k, t)
    result = opt.step(imm, term)
    totals = imm.sum(-1).numpy() + term.numpy()  # S(τ_0,d,k), hand-computed (K, 3)
    for d in range(3):
        if strategy == "hierarchical":
            s = totals[:, d:].sum(1)  # Eq. 20: cost of primitives d … D
        else:
            s = totals[:, d]  # Eq. 14: cost of primitive d alone
        p = hand_eliteness(s)  # Eq. 21 / 14
        np.testing.assert_allclose(result.goal_weights[:, d].numpy(), p, rtol=1e-12)
        eps = noise[2 * d + 1]  # groups: (θ_1, g_1, θ_2, g_2, θ_3, g_3)
        expected_goal = goals_before[d] + (torch.from_numpy(p)[:, None] * eps).sum(0)  # Eq. 22–23
        torch.testing.assert_close(seq[d].goal.detach(), expected_goal, rtol=0, atol=1e-14)
    np.testing.assert_allclose(result.costs.numpy(), totals, rtol=1e-12)


def test_strategies_explore_only_what_they_learn() -> None:
    for strategy, shape_moves, goal_moves in [
        ("shape", True, False),
        ("goal", False, True),
        ("greedy", True, True),
        ("hierarchical", True, True),
    ]:
        seq = three_primitives()
        opt = PI2(seq.pi2_groups(1.0, 0.05), n_rollouts=4, strategy=strategy, seed=1)
        theta0 = seq[0].theta.detach().clone()
        goal0 = seq[0].goal.detach().clone()
        with opt.explore() as noise:
            out = seq()
        assert bool(noise[0].abs().sum() > 0) == shape_moves
        assert bool(noise[1].abs().sum() > 0) == goal_moves
        opt.step(torch.stack([(p.velocities**2).sum(-1) for p in out.primitives], 1))
        assert bool((seq[0].theta != theta0).any()) == shape_moves, strategy
        assert bool((seq[0].goal != goal0).any()) == goal_moves, strategy


def test_shape_noise_is_constant_in_time_and_decays() -> None:
    dmp = DMP(2, 5, start=[0.0, 0.0], goal=[1.0, 1.0], dtype=F64)
    opt = PI2(
        dmp.pi2_groups(sigma_shape=torch.tensor([2.0, 0.0]), sigma_goal=0.0),
        n_rollouts=4000,
        strategy="shape",
        decay=0.5,
        seed=3,
    )
    noise = opt.sample()[0]  # (K, D, B): one draw per roll-out, used at every time step
    assert noise.shape == (4000, 2, 5)
    assert noise[:, 1].abs().max() == 0  # zero exploration for dimension 2
    assert noise[:, 0].std().item() == pytest.approx(2.0, rel=0.03)  # σ is a standard deviation
    opt.step(torch.zeros(4000, dmp.n_samples, dtype=F64))
    assert opt.updates == 1
    assert opt.current_sigma(opt.param_groups[0])[0].item() == pytest.approx(1.0)
    assert opt.sample()[0][:, 0].std().item() == pytest.approx(1.0, rel=0.03)


def viapoint_1d() -> tuple[DMP, callable]:
    dmp = DMP(1, 10, start=[0.0], goal=[1.0], dtype=F64)
    i = round(0.3 / dmp.dt)

    def cost(rollout):
        x = rollout.positions[..., 0]
        c = 1e-3 * rollout.velocities[..., 0] ** 2
        c[..., i] += 1e3 * (x[..., i] - 0.5).abs()
        return c

    return dmp, cost


def test_pi2_learns_a_1d_viapoint() -> None:
    """Cost falls by more than 90 % in 50 updates (K = 8, σ = 20, γ = 0.95)."""
    for seed in range(3):
        dmp, cost = viapoint_1d()
        opt = PI2(
            dmp.pi2_groups(sigma_shape=20.0),
            n_rollouts=8,
            strategy="shape",
            decay=0.95,
            control_cost=1e-6,
            seed=seed,
        )
        with torch.no_grad():
            initial = cost(dmp()).sum().item()
        for _ in range(50):
            with opt.explore():
                rollout = dmp()
            opt.step(cost(rollout))
        with torch.no_grad():
            final = cost(dmp()).sum().item()
        assert final < 0.1 * initial, (seed, initial, final)


def run_updates(opt: PI2, seq: DMPSequence, n: int) -> None:
    for _ in range(n):
        with opt.explore():
            out = seq()
        imm = torch.stack([((p.positions - 0.5) ** 2).sum(-1) for p in out.primitives], 1)
        opt.step(imm, torch.zeros(opt.n_rollouts, 3, dtype=F64))


def test_state_dict_round_trip_reproduces_the_next_update() -> None:
    torch.manual_seed(0)
    seq_a = three_primitives()
    opt_a = PI2(seq_a.pi2_groups(5.0, 0.05), n_rollouts=5, decay=0.9, control_cost=1e-6, seed=11)
    run_updates(opt_a, seq_a, 3)
    buf = io.BytesIO()
    torch.save({"model": seq_a.state_dict(), "opt": opt_a.state_dict()}, buf)
    run_updates(opt_a, seq_a, 2)  # the uninterrupted run

    buf.seek(0)
    saved = torch.load(buf, weights_only=False)
    seq_b = three_primitives()
    seq_b.load_state_dict(saved["model"])
    opt_b = PI2(seq_b.pi2_groups(5.0, 0.05), n_rollouts=5, decay=0.9, control_cost=1e-6, seed=999)
    opt_b.load_state_dict(saved["opt"])
    assert opt_b.updates == 3
    run_updates(opt_b, seq_b, 2)  # the resumed run
    for a, b in zip(seq_a.parameters(), seq_b.parameters(), strict=True):
        torch.testing.assert_close(a, b, rtol=0, atol=0)


def test_non_finite_costs_get_zero_weight() -> None:
    seq = three_primitives()
    opt = PI2(seq.pi2_groups(1.0, 0.05), n_rollouts=4, seed=0)
    with opt.explore():
        seq()
    imm, term = crafted_costs(4, seq[0].n_samples)
    imm[1, 2, 3] = float("nan")
    term[3, 0] = float("inf")
    result = opt.step(imm, term)
    assert result.n_invalid == 2
    assert (result.weights[[1, 3]] == 0).all() and (result.goal_weights[[1, 3]] == 0).all()
    for p in seq.parameters():
        assert torch.isfinite(p).all()
    # all non-finite: refused, nothing changes
    before = [p.detach().clone() for p in seq.parameters()]
    with opt.explore():
        seq()
    with pytest.raises(NonFiniteError, match="every roll-out"):
        opt.step(torch.full_like(imm, float("nan")), term)
    for a, b in zip(before, seq.parameters(), strict=True):
        assert torch.equal(a, b)


def test_explore_restores_parameters_on_error() -> None:
    dmp = DMP(2, 3, start=[0.0, 0.0], goal=[1.0, 1.0])
    opt = PI2(dmp.pi2_groups(1.0, 0.1), n_rollouts=3, seed=0)
    before = dmp.theta.detach().clone()
    with pytest.raises(RuntimeError, match="boom"), opt.explore():
        assert dmp.theta.shape == (3, 2, 3)
        raise RuntimeError("boom")
    assert dmp.theta.shape == (2, 3) and torch.equal(dmp.theta.detach(), before)


def test_misuse_raises_clear_errors() -> None:
    dmp = DMP(2, 3, start=[0.0, 0.0], goal=[1.0, 1.0])
    groups = dmp.pi2_groups(1.0, 0.1)
    with pytest.raises(InvalidArgumentError, match="n_rollouts"):
        PI2(groups, n_rollouts=1)
    with pytest.raises(InvalidArgumentError, match="strategy"):
        PI2(groups, n_rollouts=4, strategy="random")
    with pytest.raises(InvalidArgumentError, match="decay"):
        PI2(groups, n_rollouts=4, decay=1.5)
    with pytest.raises(InvalidArgumentError, match="role"):
        PI2([{"params": [dmp.theta]}], n_rollouts=4)
    with pytest.raises(InvalidArgumentError, match="activations"):
        PI2([{"params": [dmp.theta], "role": "shape", "primitive": 0, "sigma": 1.0}], n_rollouts=4)
    with pytest.raises(InvalidArgumentError, match="sigma"):
        PI2(dmp.pi2_groups(torch.ones(5), 0.1), n_rollouts=4)
    with pytest.raises(InvalidArgumentError, match="sigma"):
        PI2(dmp.pi2_groups(-1.0, 0.1), n_rollouts=4)
    opt = PI2(groups, n_rollouts=4, seed=0)
    with pytest.raises(ExplorationError, match="pending sample"):
        opt.step(torch.zeros(4, dmp.n_samples))
    with opt.explore():
        dmp()
        with pytest.raises(ExplorationError, match="inside"):
            opt.step(torch.zeros(4, dmp.n_samples))
    with pytest.raises(InvalidArgumentError, match="immediate"):
        opt.step(torch.zeros(3, dmp.n_samples))
    with pytest.raises(InvalidArgumentError, match="time steps"):
        opt.step(torch.zeros(4, dmp.n_samples + 1))
    with pytest.raises(InvalidArgumentError, match="terminal"):
        opt.step(torch.zeros(4, dmp.n_samples), torch.zeros(4, 2))
    with pytest.raises(InvalidArgumentError, match="floating"):
        opt.step(torch.zeros(4, dmp.n_samples, dtype=torch.int64))
    with pytest.raises(InvalidArgumentError, match="device"):
        opt.step(torch.zeros(4, dmp.n_samples, device="meta"))
    with torch.no_grad():
        dmp.theta[0, 0] = float("nan")
    with pytest.raises(NonFiniteError, match="parameter"):
        opt.step(torch.zeros(4, dmp.n_samples))
    with pytest.raises(InvalidArgumentError, match="pi2"):
        opt.load_state_dict({"state": {}, "param_groups": []})


def test_explore_can_include_the_noise_free_policy() -> None:
    dmp = DMP(2, 3, start=[0.0, 0.0], goal=[1.0, 1.0], dtype=F64)
    opt = PI2(dmp.pi2_groups(1.0, 0.1), n_rollouts=4, seed=0)
    mean_theta, mean_goal = dmp.theta.detach().clone(), dmp.goal.detach().clone()
    with opt.explore(include_mean=True) as noise:
        assert dmp.theta.shape == (5, 2, 3) and noise[0].shape == (4, 2, 3)
        assert torch.equal(dmp.theta[4], mean_theta) and torch.equal(dmp.goal[4], mean_goal)
        torch.testing.assert_close(dmp.theta[:4], mean_theta + noise[0], rtol=0, atol=0)
        out = dmp()
    opt.step(out.velocities[:4].pow(2).sum(-1))
    assert opt.updates == 1


# ------------------------------------------------------------------ the step against Eq. 7–23
def literal_update(theta, noise, goal_noise, act, imm, term, r, h=10.0):
    """One PI² update of one DMP (strategy "hierarchical", one primitive) loop by loop with
    the full matrices M_i of Eq. 8: (δθ, δg, S_0)."""
    k_, d_, b_ = noise.shape
    n = act.shape[0]
    m = [np.outer(w, w) / (w @ w) if w @ w > 0 else np.zeros((b_, b_)) for w in act]
    ctrl = np.array(
        [
            [
                sum(
                    0.5 * r * (theta[d] + m[i] @ noise[k, d]) @ (theta[d] + m[i] @ noise[k, d])
                    for d in range(d_)
                )
                for i in range(n)
            ]
            for k in range(k_)
        ]
    )
    s = np.array(
        [[term[k] + imm[k, i:].sum() + ctrl[k, i + 1 :].sum() for i in range(n)] for k in range(k_)]
    )  # Eq. 7
    p = np.stack([hand_eliteness(s[:, i], h) for i in range(n)], 1)  # Eq. 9
    delta = np.zeros((d_, b_))
    for d in range(d_):
        per_step = [sum(p[k, i] * m[i] @ noise[k, d] for k in range(k_)) for i in range(n)]  # (10)
        for j in range(b_):
            num = sum((n - i) * act[i, j] * per_step[i][j] for i in range(n))
            den = sum((n - i) * act[i, j] for i in range(n))
            delta[d, j] = num / den  # Eq. 11
    goal_delta = hand_eliteness(s[:, 0], h) @ goal_noise  # Eq. 20–22 with D = 1
    return delta, goal_delta, s[:, 0]


def step_once(dtype: torch.dtype, k: int, r: float) -> tuple:
    """One step of a 2-D DMP: (dmp, [θ, g] before, [ε^θ, ε^g], immediate, terminal, result)."""
    dmp = DMP(2, 4, duration=0.2, start=[0.0, 0.0], goal=[1.0, 1.0], dtype=dtype)
    with torch.no_grad():
        dmp.theta.copy_(torch.tensor([[5.0, -3.0, 2.0, 1.0], [0.0, 4.0, -6.0, 2.0]]))
    before = [dmp.theta.detach().clone(), dmp.goal.detach().clone()]
    opt = PI2(dmp.pi2_groups(3.0, 0.05), n_rollouts=k, control_cost=r, seed=5)
    with opt.explore() as noise:
        out = dmp()
    imm = (out.positions - 0.7).pow(2).sum(-1) + 1e-3 * out.accelerations.pow(2).sum(-1)
    term = torch.linspace(0.0, 1.0, k, dtype=dtype)
    result = opt.step(imm, term)
    return dmp, before, [e.detach().clone() for e in noise], imm.detach(), term, result


@pytest.mark.parametrize("path", ["fast", "general", "blocks"])
def test_step_matches_a_literal_implementation_of_eq_7_to_23(path, monkeypatch) -> None:
    """The fast path (all valid), the general one (as with invalid or huge costs) and the
    blocked one (large K) all give the update of the loop-by-loop formulas (float64)."""
    if path == "general":
        monkeypatch.setattr(torchdmp.pi2, "FAST_PATH_BOUND", 0.0)
    if path == "blocks":
        monkeypatch.setattr(upd, "BLOCK_ELEMENTS", 1)  # blocks of 16 roll-outs
    k, r = 40, 1e-2
    dmp, (theta, goal), (eps, eps_g), imm, term, result = step_once(F64, k, r)
    act = dmp.activations.numpy()
    assert (act.sum(1) == 0).any()  # with a settling phase (M_t = 0)
    delta, goal_delta, s0 = literal_update(
        theta.numpy(), eps.numpy(), eps_g.numpy(), act, imm.numpy(), term.numpy(), r
    )
    np.testing.assert_allclose(result.costs[:, 0].numpy(), s0, rtol=1e-12)
    np.testing.assert_allclose((dmp.theta.detach() - theta).numpy(), delta, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose((dmp.goal.detach() - goal).numpy(), goal_delta, rtol=1e-9)
    assert not result.skipped and result.n_invalid == 0


def test_a_float32_step_agrees_with_the_float64_literal_update() -> None:
    """float32 model: its noise, in float32, is exact in float64; the step's two large
    products in float32 keep the update within 1e-5 (relative to its largest entry)."""
    k, r = 40, 1e-2
    dmp, (theta, goal), (eps, eps_g), imm, term, result = step_once(torch.float32, k, r)
    f = lambda x: x.to(F64).numpy()  # noqa: E731
    delta, goal_delta, s0 = literal_update(
        f(theta), f(eps), f(eps_g), f(dmp.activations), f(imm), f(term), r
    )
    assert result.costs.dtype == F64
    np.testing.assert_allclose(result.costs[:, 0].numpy(), s0, rtol=1e-6)
    got = f(dmp.theta.detach()) - f(theta)
    assert np.abs(got - delta).max() <= 1e-5 * np.abs(delta).max() + 1e-6
    np.testing.assert_allclose(f(dmp.goal.detach()) - f(goal), goal_delta, rtol=1e-4, atol=1e-7)


def test_explore_builds_no_autograd_graph() -> None:
    dmp = DMP(2, 3, start=[0.0, 0.0], goal=[1.0, 1.0])
    frozen = DMP(2, 3, start=[0.0, 0.0], goal=[1.0, 1.0])
    frozen.goal.requires_grad_(False)
    opt = PI2(dmp.pi2_groups(1.0, 0.1) + frozen.pi2_groups(1.0, 0.1, primitive=1), n_rollouts=3)
    with opt.explore():
        assert not dmp.theta.requires_grad and not dmp.goal.requires_grad
        out = dmp()
        assert not out.positions.requires_grad and out.positions.grad_fn is None
        frozen()
    assert dmp.theta.requires_grad and dmp.goal.requires_grad  # restored
    assert frozen.theta.requires_grad and not frozen.goal.requires_grad  # each as it was
    dmp().positions.sum().backward()  # gradients still work outside explore()
    assert dmp.theta.grad is not None
    opt.zero_grad()
    assert dmp.theta.grad is None


@pytest.mark.parametrize("name", ["PI2", "PIBB", "CMAES"])
def test_optimizers_do_not_import_torch_dynamo(name: str) -> None:
    """torch.optim's add_param_group, state_dict and zero_grad import torch._dynamo (~2 s)
    on first use; RolloutOptimizer (so PI2, PIBB and CMAES) implements them without it."""
    if name == "CMAES":
        pytest.importorskip("cmaes")
    code = (
        "import sys, io, torch\n"
        f"from torchdmp import DMP, {name} as Opt\n"
        "before = 'torch._dynamo' in sys.modules\n"
        "dmp = DMP(2, 3, start=[0.0, 0.0], goal=[1.0, 1.0])\n"
        "opt = Opt(dmp.pi2_groups(1.0, 0.1), n_rollouts=6, seed=0)\n"
        "with opt.explore():\n"
        "    out = dmp()\n"
        "opt.step((out.positions ** 2).sum(-1))\n"
        "opt.zero_grad()\n"
        "opt.load_state_dict(opt.state_dict())\n"
        "print(before, 'torch._dynamo' in sys.modules)\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    before, after = done.stdout.split()
    assert before == "True" or after == "False", done.stdout


def test_state_dict_is_that_of_torch_optim_with_hooks() -> None:
    dmp = DMP(2, 3, start=[0.0, 0.0], goal=[1.0, 1.0])
    opt = PI2(dmp.pi2_groups(1.0, 0.1), n_rollouts=3, seed=0)
    seen = []
    opt.register_state_dict_pre_hook(lambda o: seen.append("pre"))
    opt.register_state_dict_post_hook(lambda o, sd: seen.append("post"))
    sd = opt.state_dict()
    assert seen == ["pre", "post"]
    assert sd["state"] == {} and [g["params"] for g in sd["param_groups"]] == [[0], [1]]
    assert sd["param_groups"][0]["decay"] == 1.0 and "pi2" in sd
