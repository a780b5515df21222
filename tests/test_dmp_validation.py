"""Bad inputs to DMPs and sequences raise torchdmp errors that name the argument; finite
inputs that used to give NaN or inf are computed robustly or refused with the cause."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

import torchdmp.dmp
from torchdmp import DMP, DMPSequence, phase
from torchdmp.exceptions import (
    InsufficientMemoryError,
    InvalidArgumentError,
    NonFiniteError,
    TorchDMPError,
)

F64 = torch.float64
KAPPA = 25.0 * 6.25

# ------------------------------------------------------------------ construction
BAD_CONSTRUCTION = [
    ("centres string", {"centres": "abc"}, "centres"),
    ("centres dict", {"centres": {"a": 1}}, "centres"),
    ("centres nested", {"centres": [[1.0, 2.0]] * 5}, "centres"),
    ("widths string", {"widths": "abc"}, "widths"),
    ("widths None entries", {"widths": [None] * 5}, "widths"),
    ("widths zero", {"widths": [1.0, 1.0, 0.0, 1.0, 1.0]}, "widths"),
    ("dtype int64", {"dtype": torch.int64}, "dtype"),
    ("dtype bool", {"dtype": torch.bool}, "dtype"),
    ("dtype complex", {"dtype": torch.complex64}, "dtype"),
    ("dtype string", {"dtype": "float32"}, "dtype"),
    ("device unknown", {"device": "abc"}, "device"),
    ("device float", {"device": 3.5}, "device"),
    ("start string", {"start": "ab"}, "start"),
    ("settling negative", {"settling_time": -1.0}, "settling_time"),
    ("forcing_end", {"forcing_end": "stop"}, "forcing_end"),
]
if not torch.cuda.is_available():
    BAD_CONSTRUCTION.append(("cuda without CUDA", {"device": "cuda"}, "device"))


@pytest.mark.parametrize(
    ("kwargs", "word"), [c[1:] for c in BAD_CONSTRUCTION], ids=[c[0] for c in BAD_CONSTRUCTION]
)
def test_bad_construction_arguments_are_named(kwargs: dict, word: str) -> None:
    with pytest.raises(InvalidArgumentError, match=word):
        DMP(2, 5, **kwargs)


@pytest.mark.parametrize("name", ["start", "goal"])
def test_non_finite_construction_arguments_are_named(name: str) -> None:
    with pytest.raises(NonFiniteError, match=name):
        DMP(2, 5, **{name: [math.nan, 0.0]})


# ------------------------------------------------------------------ roll-out
def _zeros(*shape: int) -> torch.Tensor:
    return torch.zeros(*shape)


BAD_ROLLOUTS = [
    (
        "theta and goal batches",
        {"theta": _zeros(8, 2, 5), "goal": _zeros(5, 2)},
        InvalidArgumentError,
        r"theta \(8,\), goal \(5,\)",
    ),
    (
        "start_velocity batch",
        {"theta": _zeros(8, 2, 5), "start_velocity": _zeros(3, 2)},
        InvalidArgumentError,
        r"start_velocity \(3,\)",
    ),
    (
        "start batch",
        {"goal": _zeros(4, 2), "start": _zeros(2, 3, 2)},
        InvalidArgumentError,
        r"start \(2, 3\)",
    ),
    ("coupling int", {"coupling": 5}, InvalidArgumentError, "coupling"),
    ("coupling tensor", {"coupling": _zeros(2)}, InvalidArgumentError, "coupling"),
    (
        "coupling batch",
        {"theta": _zeros(8, 2, 5), "coupling": lambda t, x, xd: _zeros(5, 2)},
        InvalidArgumentError,
        r"coupling must return .*got \(5, 2\)",
    ),
    (
        "coupling bigger batch",
        {"coupling": lambda t, x, xd: _zeros(3, 2)},
        InvalidArgumentError,
        "coupling",
    ),
    (
        "coupling scalar",
        {"coupling": lambda t, x, xd: torch.tensor(0.0)},
        InvalidArgumentError,
        "coupling",
    ),
    ("coupling list", {"coupling": lambda t, x, xd: [0.0, 0.0]}, InvalidArgumentError, "list"),
    (
        "coupling dtype",
        {"coupling": lambda t, x, xd: torch.zeros(2, dtype=F64)},
        InvalidArgumentError,
        "coupling.*float64",
    ),
    (
        "coupling nan",
        {"coupling": lambda t, x, xd: x * math.nan},
        NonFiniteError,
        "coupling",
    ),
    ("theta nan", {"theta": torch.full((3, 2, 5), math.nan)}, NonFiniteError, "theta"),
    ("theta inf", {"theta": torch.full((2, 5), -math.inf)}, NonFiniteError, "theta"),
    ("goal inf", {"goal": torch.tensor([0.0, math.inf])}, NonFiniteError, "goal"),
    ("start nan", {"start": torch.tensor([math.nan, 0.0])}, NonFiniteError, "start"),
    (
        "start_velocity nan",
        {"start_velocity": torch.full((4, 2), math.nan)},
        NonFiniteError,
        "start_velocity",
    ),
]


@pytest.mark.parametrize(
    ("kwargs", "error", "pattern"),
    [c[1:] for c in BAD_ROLLOUTS],
    ids=[c[0] for c in BAD_ROLLOUTS],
)
def test_bad_rollout_arguments_are_named(kwargs: dict, error: type, pattern: str) -> None:
    dmp = DMP(2, 5, goal=[1.0, 0.5])
    with pytest.raises(error, match=pattern):
        dmp(**kwargs)


def test_broadcasting_batches_still_work() -> None:
    """The checks refuse only shapes that do not broadcast: (4, 1) θ with (3,) goals."""
    dmp = DMP(2, 5, goal=[1.0, 0.5], dtype=F64)
    theta = torch.randn(4, 1, 2, 5, dtype=F64)
    goal = torch.randn(3, 2, dtype=F64)
    out = dmp(theta=theta, goal=goal, start_velocity=torch.ones(2, dtype=F64))
    assert out.positions.shape == (4, 3, dmp.n_samples, 2)
    single = dmp(theta=theta[2, 0], goal=goal[1], start_velocity=torch.ones(2, dtype=F64))
    torch.testing.assert_close(out.positions[2, 1], single.positions, atol=1e-12, rtol=0)
    # a batched start velocity with an unbatched θ, also through the coupled path
    v0 = torch.randn(6, 2, dtype=F64)
    closed = dmp(start_velocity=v0)
    coupled = dmp(start_velocity=v0, coupling=lambda t, x, xd: torch.zeros_like(x))
    assert coupled.positions.shape == (6, dmp.n_samples, 2)
    torch.testing.assert_close(closed.positions, coupled.positions, atol=1e-11, rtol=0)


BAD_SEQUENCES = [
    ("a single DMP", lambda: DMPSequence(DMP(2)), "list of DMPs"),
    ("an int", lambda: DMPSequence(5), "primitives"),
    ("a tensor", lambda: DMPSequence(torch.zeros(2)), "primitives"),
    ("not DMPs", lambda: DMPSequence([DMP(2), torch.nn.Linear(2, 2)]), r"primitives\[1\]"),
    ("mixed dtypes", lambda: DMPSequence([DMP(2), DMP(2, dtype=F64)]), r"primitives\[1\]"),
    ("coupling int", lambda: DMPSequence([DMP(2), DMP(2)])(coupling=5), "coupling"),
    ("coupling entry", lambda: DMPSequence([DMP(2), DMP(2)])(coupling=[None, 5]), "coupling"),
]


@pytest.mark.parametrize(
    ("make", "word"), [c[1:] for c in BAD_SEQUENCES], ids=[c[0] for c in BAD_SEQUENCES]
)
def test_bad_sequences_are_named(make, word: str) -> None:
    with pytest.raises(InvalidArgumentError, match=word):
        make()


# ------------------------------------------------------------------ narrow kernels
def test_very_narrow_kernels_give_a_finite_normalised_basis() -> None:
    """widths = 1e7: every kernel underflows to 0 between the centres; the normalised basis
    w_j/Σw is still a convex combination (here: the nearest kernel), not 0/0."""
    dmp = DMP(2, 10, goal=[1.0, 1.0], widths=[1e7] * 10, dtype=F64)
    assert bool((dmp.activations[: dmp.movement_samples] ** 2).sum(-1).eq(0).any())
    out = dmp(theta=torch.randn(4, 2, 10, dtype=F64))
    for field in ("positions", "velocities", "accelerations", "forcing"):
        assert bool(torch.isfinite(getattr(out, field)).all()), field
    # reference: w_j/Σ_k w_k = 1 / Σ_k exp(l_k − l_j), l = −½ h (s − c)² (no max shift)
    s = dmp.phase.numpy()[:, None]
    log_w = -0.5 * 1e7 * (s - dmp.centres.numpy()) ** 2
    with np.errstate(over="ignore"):
        ratio = 1.0 / np.exp(log_w[:, None, :] - log_w[:, :, None]).sum(-1)
    s_end = math.exp(-dmp.alpha_phase)
    gate = np.where(dmp.time.numpy() < dmp.duration - 1e-12, (s[:, 0] - s_end) / (1 - s_end), 0)
    np.testing.assert_allclose(dmp.basis.numpy(), gate[:, None] * ratio, atol=1e-15)
    np.testing.assert_allclose(dmp.basis.sum(-1).numpy(), gate, atol=1e-15)


def test_ordinary_kernels_keep_the_direct_formula_bit_for_bit() -> None:
    for forcing_end in ("vanish", "decay"):
        dmp = DMP(3, 15, forcing_end=forcing_end, dtype=F64)
        factor = dmp.basis.sum(-1)  # the gate or s
        w = phase.kernels(dmp.phase, dmp.centres, dmp.widths)
        expected = phase.normalised_basis(dmp.phase, w, factor if forcing_end == "vanish" else None)
        if forcing_end == "vanish":
            s_end = float(phase.phase(torch.tensor(dmp.duration, dtype=F64), dmp.alpha_phase, 1.0))
            gate = phase.forcing_gate(dmp.phase, s_end)
            gate = torch.where(dmp.time < dmp.duration - 1e-9 * dmp.dt, gate, 0.0)
            expected = phase.normalised_basis(dmp.phase, w, gate)
        # the buffers hold no subnormal numbers (flushed to 0 once, see dmp._rounded)
        expected = torch.where(expected.abs() < torch.finfo(F64).tiny, 0.0, expected)
        assert torch.equal(dmp.basis, expected)


# ------------------------------------------------------------------ overflow
def test_theta_that_overflows_the_rollout_is_refused_naming_theta() -> None:
    dmp = DMP(2, 10, goal=[1.0, 1.0], forcing_gain=KAPPA)
    with pytest.raises(
        NonFiniteError, match=r"overflows torch.float32: theta \(\|θ\| up to 1e\+38"
    ):
        dmp(theta=torch.full((3, 2, 10), 1e38))
    with pytest.raises(NonFiniteError, match="overflows"):
        dmp(theta=torch.full((2, 10), 1e38), coupling=lambda t, x, xd: torch.zeros_like(x))
    with pytest.raises(NonFiniteError, match=r"overflows torch\.float64"):
        DMP(2, 10, goal=[1.0, 1.0], forcing_gain=KAPPA, dtype=F64)(
            theta=torch.full((2, 10), 1e307, dtype=F64)
        )


def test_large_theta_that_does_not_overflow_is_accepted_and_exact() -> None:
    """θ = 1e37 in float32 with κ = 1 stays below 3.4e38: no false alarm, and the roll-out
    equals the float64 one (which is linear in θ) to float32 precision."""
    theta = torch.full((2, 10), 1e37)
    out32 = DMP(2, 10, goal=[1.0, 1.0])(theta=theta)
    out64 = DMP(2, 10, goal=[1.0, 1.0], dtype=F64)(theta=theta.double())
    assert bool(torch.isfinite(out32.accelerations).all())
    rel = (out32.positions.double() - out64.positions).abs().max() / out64.positions.abs().max()
    assert rel < 1e-5


# ------------------------------------------------------------------ memory
def test_a_batch_that_cannot_fit_says_how_much_it_needs() -> None:
    """K = 10⁹ (an expanded θ costs nothing): refused before anything is allocated."""
    dmp = DMP(2, 10)
    theta = torch.zeros(2, 10).expand(10**9, 2, 10)
    with pytest.raises(InsufficientMemoryError, match=r"needs .* 4\.8 TB \(4 tensors of shape"):
        dmp(theta=theta)
    assert issubclass(InsufficientMemoryError, MemoryError | TorchDMPError)


def test_the_memory_check_refuses_only_batches_that_do_not_fit(monkeypatch) -> None:
    dmp = DMP(2, 10)
    theta = torch.zeros(4000, 2, 10)
    need = 4 * 4000 * dmp.n_samples * 2 * 4  # bytes of the four (K, T, D) float32 outputs
    monkeypatch.setattr(torchdmp.dmp, "MEMORY_CHECK_FROM", 1)
    monkeypatch.setattr(torchdmp._checks, "available_memory", lambda device: need - 1)
    with pytest.raises(InsufficientMemoryError, match=r"19\.2 MB .*batches of at most 1999"):
        dmp(theta=theta)
    monkeypatch.setattr(torchdmp._checks, "available_memory", lambda device: need + 1)
    assert dmp(theta=theta).positions.shape == (4000, dmp.n_samples, 2)


def test_an_allocator_failure_becomes_a_memory_error_with_the_figure(monkeypatch) -> None:
    dmp = DMP(2, 10)

    def fail(*args, **kwargs):
        raise RuntimeError("DefaultCPUAllocator: can't allocate memory: you tried to allocate 9")

    monkeypatch.setattr(torchdmp.dmp.DMP, "_uncoupled", fail)
    with pytest.raises(InsufficientMemoryError, match=r"batch shape \(7,\).*33\.6 kB") as info:
        dmp(theta=torch.zeros(7, 2, 10))
    assert isinstance(info.value.__cause__, RuntimeError)

    def other(*args, **kwargs):
        raise RuntimeError("something else")

    monkeypatch.setattr(torchdmp.dmp.DMP, "_uncoupled", other)
    with pytest.raises(RuntimeError, match="something else"):  # not disguised
        dmp(theta=torch.zeros(7, 2, 10))


def test_a_time_grid_that_cannot_fit_is_refused_naming_dt(monkeypatch) -> None:
    with pytest.raises(InsufficientMemoryError, match=r"dt = 1e-12 s .*1500000000000 samples"):
        DMP(2, 10, dt=1e-12)

    def fail(*args, **kwargs):
        raise RuntimeError("DefaultCPUAllocator: can't allocate memory")

    monkeypatch.setattr(torchdmp.dmp.integrator, "forced_response", fail)
    with pytest.raises(InsufficientMemoryError, match="larger dt"):
        DMP(2, 10)


# ------------------------------------------------------------------ .to(float64)
def test_converting_to_float64_is_as_precise_as_building_in_float64() -> None:
    kwargs = {"start": [0.25, -0.5], "goal": [1.0, 0.75], "forcing_gain": KAPPA}
    built = DMP(2, 10, dtype=F64, **kwargs)
    converted = DMP(2, 10, dtype=torch.float32, **kwargs)
    # the float32 buffers are rounded (the defect: they used to be all .to() had)
    assert (converted.basis.double() - built.basis).abs().max() > 1e-9
    converted = converted.to(F64)
    for name, buffer in built.named_buffers():
        assert torch.equal(dict(converted.named_buffers())[name], buffer), name
    theta = 2.0 * torch.randn(5, 2, 10, generator=torch.Generator().manual_seed(0), dtype=F64)
    a, b = built(theta=theta), converted(theta=theta)
    torch.testing.assert_close(a.positions, b.positions, atol=1e-12, rtol=0)
    torch.testing.assert_close(a.accelerations, b.accelerations, atol=1e-10, rtol=0)
    # round trips and the other conversion methods
    again = converted.half().float().double()
    torch.testing.assert_close(again(theta=theta).positions, a.positions, atol=1e-12, rtol=0)
    assert again.basis.dtype == F64 and again.float().basis.dtype == torch.float32
    rounded = torchdmp.dmp._rounded(built.basis, torch.float32, None)  # subnormals flushed
    torch.testing.assert_close(again.float().basis, rounded, atol=0, rtol=0)


# ------------------------------------------------------------------ imitation
def test_imitation_refuses_an_amplitude_far_below_the_movement() -> None:
    """Out 0.5 m and back to 1e-6 m of the start: θ would be ~1e7; refused, naming it."""
    dmp = DMP(2, 10, dtype=F64)
    t = dmp.time[: dmp.movement_samples]
    line = 10 * t**3 - 15 * t**4 + 6 * t**5  # minimum jerk over 1 s, at rest at both ends
    demo = torch.stack([0.5 * torch.sin(math.pi * line) ** 2 + 1e-6 * line, 0.3 * line], -1)
    with pytest.raises(InvalidArgumentError, match=r"positions: dimension 0 .*amplitude='none'"):
        dmp.imitate(demo)
    assert bool((dmp.theta == 0).all())  # nothing was changed
    # the same demonstration with amplitude="none" fits with a moderate θ
    free = DMP(2, 15, amplitude="none", forcing_gain=KAPPA, dtype=F64)
    free.imitate(demo)
    assert float(free.theta.detach().abs().max()) < 10.0
    moving = free.time < free.duration
    assert (free().positions[moving] - demo[: int(moving.sum())]).abs().max() < 5e-3


def test_imitation_of_a_small_but_proportional_amplitude_is_scale_free() -> None:
    """A 1 µm minimum-jerk line is fitted with the same θ as a 1 m one (θ ∝ f/(g − x₀))."""
    dmp = DMP(1, 10, dtype=F64)
    u = (dmp.time / dmp.duration).clamp(max=1.0)[:, None]
    line = 10 * u**3 - 15 * u**4 + 6 * u**5
    big = dmp.imitate(line).theta.detach().clone()
    small = dmp.imitate(1e-6 * line).theta.detach().clone()
    torch.testing.assert_close(small, big, atol=1e-6 * float(big.abs().max()), rtol=0)
