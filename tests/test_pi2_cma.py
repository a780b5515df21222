"""PI²-CMA: PI2(..., covariance_adaptation=True) (Stulp & Sigaud 2012)."""

from __future__ import annotations

import io

import numpy as np
import pytest
import torch
import viapoint2d

from torchdmp import DMP, PI2
from torchdmp.exceptions import InvalidArgumentError

FLOOR = 0.1


def cma(seq, **kw) -> PI2:
    return PI2(viapoint2d.groups(seq), 8, covariance_adaptation=True, seed=4, **kw)


def run(seq, opt: PI2, n: int) -> None:
    for _ in range(n):
        with opt.explore():
            rollout = seq()
        opt.step(viapoint2d.costs(rollout))


def test_covariances_stay_spd_and_above_their_bound() -> None:
    seq = viapoint2d.make_sequence()
    opt = cma(seq, decay=0.5)
    run(seq, opt, 8)
    for group, cov in zip(opt.param_groups, opt.covariances, strict=True):
        sigma = group["sigma"]
        if cov is None:
            assert not bool((sigma > 0).any())
            continue
        if group["role"] == "goal":
            active = sigma > 0
            assert bool((cov[active] >= FLOOR**2 * sigma[active] ** 2 * (1 - 1e-12)).all())
            assert bool((cov[~active] == 0).all())
            continue
        for j in range(cov.shape[0]):
            c = cov[j]
            assert torch.equal(c, c.T)
            white = c / sigma[j] ** 2
            assert float(torch.linalg.eigvalsh(white).min()) >= FLOOR**2 * (1 - 1e-9)
            torch.linalg.cholesky(c)  # positive definite
    # the decay γ = 0.5 is not applied: after 8 updates σ γ^u would be 0.004 of σ
    assert float(opt.current_sigma(opt.param_groups[0]).min()) >= FLOOR * 1.0 * (1 - 1e-9)


def _bounded(cov: np.ndarray, s: np.ndarray, floor: float) -> np.ndarray:
    white = cov / np.outer(s, s)
    values, vectors = np.linalg.eigh(0.5 * (white + white.T))
    return (vectors * np.maximum(values, floor**2)) @ vectors.T * np.outer(s, s)


def test_the_covariance_update_equals_a_hand_written_reference() -> None:
    """One DMP, strategy hierarchical, no control cost: S_i = φ + Σ_{j≥i} r_j,
    P_i = softmax(−h norm(S_i)), P̄ = Σ_i (N − i) P_i / Σ_i (N − i), Σ_j = Σ_k P̄_k ε ε ᵀ."""
    dmp = DMP(2, 4, duration=0.3, start=[0.0, 0.0], goal=[1.0, 1.0], dtype=torch.float64)
    sigma_goal = torch.tensor([0.05, 0.2], dtype=torch.float64)
    opt = PI2(
        dmp.pi2_groups(sigma_shape=[1.0, 2.0], sigma_goal=sigma_goal),
        6,
        covariance_adaptation=True,
        covariance_floor=FLOOR,
        seed=0,
    )
    generator = torch.Generator()
    generator.set_state(opt._generator.get_state())
    noise = [n.clone() for n in opt.sample()]
    # the first sample is L z with L = diag(σ_j) per dimension, z from the generator
    z = torch.randn((6, 2, 4), generator=generator, dtype=torch.float64)
    torch.testing.assert_close(noise[0], z * torch.tensor([1.0, 2.0])[None, :, None])
    t = opt.param_groups[0]["activations"].shape[0]
    rng = np.random.default_rng(5)
    r = rng.uniform(0.0, 1.0, (6, t))
    phi = rng.uniform(0.0, 3.0, 6)
    opt.step(torch.tensor(r), torch.tensor(phi))

    h = 10.0
    s = phi[:, None] + np.cumsum(r[:, ::-1], 1)[:, ::-1]  # (K, N), S_i
    probs = np.exp(-h * (s - s.min(0)) / (s.max(0) - s.min(0)))
    probs /= probs.sum(0)
    n = t
    w = n - np.arange(n)  # N − i
    p_bar = probs @ w / w.sum()
    eps = noise[0].numpy()
    got_shape, got_goal = opt.covariances
    for j, sig in enumerate((1.0, 2.0)):
        sample = sum(p_bar[k] * np.outer(eps[k, j], eps[k, j]) for k in range(6))
        expected = _bounded(sample, np.full(4, sig), FLOOR)
        np.testing.assert_allclose(got_shape[j].numpy(), expected, rtol=1e-10, atol=1e-14)
    eg = noise[1].numpy()
    p0 = probs[:, 0]  # one primitive: Eq. 21's weights are those of S_0
    var = (p0[:, None] * eg**2).sum(0)
    expected_goal = np.maximum(var, FLOOR**2 * sigma_goal.numpy() ** 2)
    np.testing.assert_allclose(got_goal.numpy(), expected_goal, rtol=1e-10, atol=1e-16)
    # and the next sample draws ε = L z with L the Cholesky factor of the new Σ
    generator.set_state(opt._generator.get_state())
    nxt = opt.sample()
    z = torch.randn((6, 2, 4), generator=generator, dtype=torch.float64)
    chol = torch.linalg.cholesky(got_shape)
    torch.testing.assert_close(nxt[0], torch.einsum("jbc,kjc->kjb", chol, z))


def test_state_round_trip_is_bit_identical_and_all_or_nothing() -> None:
    seq = viapoint2d.make_sequence()
    opt = cma(seq)
    run(seq, opt, 3)
    buf = io.BytesIO()
    torch.save({"opt": opt.state_dict(), "model": seq.state_dict()}, buf)
    buf.seek(0)
    saved = torch.load(buf, weights_only=True)
    assert saved["opt"]["pi2"]["covariance_adaptation"] is True
    run(seq, opt, 3)

    other = viapoint2d.make_sequence()
    other.load_state_dict(saved["model"])
    resumed = cma(other)
    resumed.load_state_dict(saved["opt"])
    run(other, resumed, 3)
    for a, b in zip(seq.parameters(), other.parameters(), strict=True):
        assert torch.equal(a, b)
    for a, b in zip(opt.covariances, resumed.covariances, strict=True):
        assert (a is None and b is None) or torch.equal(a, b)

    # a state of the other kind, or with a broken covariance, is refused and changes nothing
    plain = PI2(viapoint2d.groups(other), 8, seed=4)
    with pytest.raises(InvalidArgumentError, match="covariance_adaptation"):
        plain.load_state_dict(saved["opt"])
    with pytest.raises(InvalidArgumentError, match="covariance_adaptation: saved False"):
        cma(other).load_state_dict(plain.state_dict())
    broken = dict(saved["opt"])
    broken["pi2"] = dict(broken["pi2"])
    broken["pi2"]["covariances"] = [c if c is None else c[:1] for c in broken["pi2"]["covariances"]]
    target = cma(viapoint2d.make_sequence())
    before = target.covariances
    with pytest.raises(InvalidArgumentError, match="group 0 covariance"):
        target.load_state_dict(broken)
    assert target.updates == 0
    assert all(
        (a is None and b is None) or torch.equal(a, b)
        for a, b in zip(before, target.covariances, strict=True)
    )


def test_without_adaptation_the_state_is_laid_out_as_before() -> None:
    seq = viapoint2d.make_sequence()
    opt = PI2(viapoint2d.groups(seq), 8, seed=0)
    assert list(opt.state_dict()["pi2"]) == [
        "updates",
        "skipped_steps",
        "generator",
        "n_rollouts",
        "strategy",
        "eliteness",
        "min_valid",
    ]
    assert opt.covariances == ()


@pytest.mark.parametrize(
    ("kwargs", "word"),
    [({"covariance_adaptation": 1}, "covariance_adaptation"), ({"covariance_floor": 0}, "floor")],
)
def test_bad_covariance_settings_are_refused(kwargs, word) -> None:
    seq = viapoint2d.make_sequence()
    with pytest.raises(InvalidArgumentError, match=word):
        PI2(viapoint2d.groups(seq), 8, **kwargs)
