"""PI² update rules (Eq. 7–16, 20–23) against loop-by-loop references written from the paper."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import linprog

from torchdmp import pi2_updates as upd

F64 = torch.float64


def reference_shape_update(weights, noise, activations):
    """Eq. 8, 10, 11 with explicit loops and the full matrix M = w wᵀ / (wᵀ w)."""
    k_, d_, b_ = noise.shape
    n = activations.shape[0]
    out = np.zeros((d_, b_))
    for d in range(d_):
        per_step = np.zeros((n, b_))
        for i in range(n):
            w = activations[i]
            # no active kernel (settling phase): θ has no effect, M = 0
            m = np.outer(w, w) / (w @ w) if w @ w > 0 else np.zeros((b_, b_))
            per_step[i] = sum(weights[k, i] * m @ noise[k, d] for k in range(k_))
        for j in range(b_):
            num = sum((n - i) * activations[i, j] * per_step[i, j] for i in range(n))
            den = sum((n - i) * activations[i, j] for i in range(n))
            out[d, j] = num / den
    return out


def test_shape_update_matches_loops() -> None:
    rng = np.random.default_rng(0)
    k, t, d, b = 5, 12, 2, 4
    act = rng.uniform(0.01, 1.0, (t, b))
    weights = rng.dirichlet(np.ones(k), size=t).T  # (K, T), columns sum to 1
    noise = rng.normal(size=(k, d, b))
    got = upd.shape_update(
        torch.from_numpy(weights), torch.from_numpy(noise), torch.from_numpy(act)
    )
    np.testing.assert_allclose(got.numpy(), reference_shape_update(weights, noise, act), atol=1e-12)


def test_shape_update_ignores_steps_without_active_kernels() -> None:
    """The settling phase of a DMP has w_t = 0: those steps add nothing and cause no NaN."""
    rng = np.random.default_rng(5)
    k, t, d, b = 6, 15, 2, 4
    act = rng.uniform(0.01, 1.0, (t, b))
    act[10:] = 0.0
    weights = rng.dirichlet(np.ones(k), size=t).T
    noise = rng.normal(size=(k, d, b))
    args = (torch.from_numpy(weights), torch.from_numpy(noise), torch.from_numpy(act))
    got = upd.shape_update(*args)
    np.testing.assert_allclose(got.numpy(), reference_shape_update(weights, noise, act), atol=1e-12)
    a = upd.projected_noise_coefficients(args[1], args[2])
    assert bool(torch.isfinite(a).all()) and bool((a[..., 10:] == 0).all())


def test_equal_costs_give_the_projected_time_averaged_mean_noise() -> None:
    rng = np.random.default_rng(1)
    k, t, d, b = 8, 20, 3, 5
    act = rng.uniform(0.01, 1.0, (t, b))
    noise = rng.normal(size=(k, d, b))
    w = upd.eliteness_weights(torch.full((k, t), 3.0, dtype=F64), 10.0)
    torch.testing.assert_close(w, torch.full((k, t), 1.0 / k, dtype=F64))
    got = upd.shape_update(w, torch.from_numpy(noise), torch.from_numpy(act)).numpy()
    mean = noise.mean(0)  # (D, B)
    expected = np.zeros((d, b))
    for j in range(b):
        num = np.zeros(d)
        den = 0.0
        for i in range(t):
            wi = act[i]
            projected = (mean @ wi)[:, None] * wi[None, :] / (wi @ wi)  # M_i applied to mean ε
            num += (t - i) * wi[j] * projected[:, j]
            den += (t - i) * wi[j]
        expected[:, j] = num / den
    np.testing.assert_allclose(got, expected, atol=1e-12)


def test_eliteness_weights_by_hand() -> None:
    costs = torch.tensor([[1.0], [2.0], [3.0]], dtype=F64)
    got = upd.eliteness_weights(costs, 10.0)[:, 0]
    e = np.exp(-10.0 * np.array([0.0, 0.5, 1.0]))
    np.testing.assert_allclose(got.numpy(), e / e.sum())
    valid = torch.tensor([True, False, True])
    got = upd.eliteness_weights(costs, 10.0, valid)[:, 0]
    e = np.exp(-10.0 * np.array([0.0, 1.0]))
    np.testing.assert_allclose(got.numpy(), [e[0] / e.sum(), 0.0, e[1] / e.sum()])


def test_cost_to_go_and_control_cost_by_hand() -> None:
    imm = torch.tensor([[1.0, 2.0, 3.0]], dtype=F64)
    term = torch.tensor([10.0], dtype=F64)
    ctrl = torch.tensor([[0.1, 0.2, 0.4]], dtype=F64)
    got = upd.cost_to_go(imm, term, ctrl)
    # S_i = φ + Σ_{j≥i} r_j + Σ_{j>i} ctrl_j
    expected = [10 + 6 + 0.6, 10 + 5 + 0.4, 10 + 3 + 0.0]
    np.testing.assert_allclose(got[0].numpy(), expected)
    rng = np.random.default_rng(2)
    theta, noise, act = (
        rng.normal(size=(2, 3)),
        rng.normal(size=(4, 2, 3)),
        rng.uniform(0.1, 1, (5, 3)),
    )
    got = upd.control_cost(
        torch.from_numpy(theta), torch.from_numpy(noise), torch.from_numpy(act), 0.3
    )
    for k in range(4):
        for i in range(5):
            w = act[i]
            m = np.outer(w, w) / (w @ w)
            v = sum(
                0.5 * 0.3 * (theta[d] + m @ noise[k, d]) @ (theta[d] + m @ noise[k, d])
                for d in range(2)
            )
            assert got[k, i].item() == pytest.approx(v, rel=1e-12)


@settings(max_examples=60, deadline=None)
@given(
    k=st.integers(2, 10),
    d=st.integers(1, 3),
    seed=st.integers(0, 2**31 - 1),
    eliteness=st.floats(0.1, 50.0),
)
def test_goal_update_lies_in_the_convex_hull_of_the_sampled_goals(k, d, seed, eliteness) -> None:
    rng = np.random.default_rng(seed)
    noise = rng.normal(scale=rng.uniform(0.01, 2.0), size=(k, d))
    costs = rng.exponential(scale=rng.uniform(0.1, 100), size=(k, 1))
    w = upd.eliteness_weights(torch.from_numpy(costs), eliteness)[:, 0]
    delta = upd.goal_update(w, torch.from_numpy(noise)).numpy()
    # feasibility LP: λ ≥ 0, Σλ = 1, Σ λ_k ε_k = δg  (an independent check of convexity)
    a_eq = np.vstack([noise.T, np.ones((1, k))])
    b_eq = np.concatenate([delta, [1.0]])
    res = linprog(np.zeros(k), A_eq=a_eq, b_eq=b_eq, bounds=[(0, None)] * k, method="highs")
    assert res.status == 0, "δg is outside the convex hull of the goal samples"


def test_subsequent_costs() -> None:
    totals = torch.tensor([[1.0, 2.0, 4.0], [3.0, 0.0, 1.0]], dtype=F64)
    torch.testing.assert_close(
        upd.subsequent_costs(totals), torch.tensor([[7.0, 6.0, 4.0], [4.0, 1.0, 1.0]], dtype=F64)
    )
