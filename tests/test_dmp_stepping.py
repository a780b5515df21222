"""The coupled roll-out's numpy loop (torchdmp._stepping) against the torch loop."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from torchdmp import DMP, _stepping
from torchdmp.exceptions import NonFiniteError

FIELDS = ("positions", "velocities", "accelerations", "coupling")


def _torch_loop(fn):
    _stepping.ENABLED = False
    try:
        return fn()
    finally:
        _stepping.ENABLED = True


class Field:
    """A state-dependent coupling with a numpy twin (same operations), zero from ``until``."""

    def __init__(self, until: float = float("inf")) -> None:
        self.until = until
        self.calls = {"torch": 0, "numpy": 0}

    def __call__(self, t, x, xd):
        self.calls["torch"] += 1
        return -5.0 * xd * x + 0.5 * (x - 0.3)

    def numpy(self, t, x, xd):
        self.calls["numpy"] += 1
        return -5.0 * xd * x + 0.5 * (x - 0.3)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("batch", [(), (4,), (2, 3)])
@pytest.mark.parametrize("until", [float("inf"), 0.4])
def test_numpy_loop_equals_torch_loop_bit_for_bit(dtype, batch, until) -> None:
    torch.manual_seed(0)
    dmp = DMP(3, 10, start=[0.1, 0.2, 0.3], goal=[1.0, 0.0, -0.5], dtype=dtype)
    theta = 30 * torch.randn(*batch, 3, 10, dtype=dtype)
    goal = dmp.goal.detach() + 0.1 * torch.randn(*batch, 3, dtype=dtype)
    for coupling in (Field(until), lambda t, x, xd: -5.0 * xd * x + torch.sin(x)):
        with torch.no_grad():
            fast = dmp(theta=theta, goal=goal, coupling=coupling)
            slow = _torch_loop(lambda c=coupling: dmp(theta=theta, goal=goal, coupling=c))
        for name in FIELDS:
            assert torch.equal(getattr(fast, name), getattr(slow, name)), name
    field = Field(until)
    with torch.no_grad():
        dmp(theta=theta, goal=goal, coupling=field)
    assert field.calls["torch"] == 0 and field.calls["numpy"] > 0


def test_gradients_take_the_torch_loop_and_agree() -> None:
    torch.manual_seed(1)
    dmp = DMP(2, 6, start=[0.0, 0.2], goal=[0.6, -0.1], dtype=torch.float64)
    theta = torch.randn(3, 2, 6, dtype=torch.float64, requires_grad=True)
    field = Field()
    out = dmp(theta=theta, coupling=field)
    assert field.calls["numpy"] == 0 and out.positions.requires_grad
    out.positions.sum().backward()
    assert theta.grad is not None and torch.isfinite(theta.grad).all()
    with torch.no_grad():
        fast = dmp(theta=theta, coupling=field)
    assert torch.equal(fast.positions, out.positions.detach())


def test_zero_coupling_equals_the_closed_form() -> None:
    torch.manual_seed(2)
    dmp = DMP(3, 10, start=[0.1, 0.2, 0.3], goal=[1.0, 0.0, -0.5], dtype=torch.float64)
    theta = 30 * torch.randn(4, 3, 10, dtype=torch.float64)
    with torch.no_grad():
        closed = dmp(theta=theta)
        for zero in (
            lambda t, x, xd: torch.zeros_like(x),
            lambda t, x, xd: torch.zeros(3, dtype=x.dtype),
        ):
            stepped = dmp(theta=theta, coupling=zero)
            for name in ("positions", "velocities", "accelerations"):
                torch.testing.assert_close(
                    getattr(stepped, name), getattr(closed, name), atol=1e-11, rtol=0
                )


@pytest.mark.parametrize("numpy_loop", [True, False])
def test_a_non_finite_coupling_names_the_first_time(numpy_loop) -> None:
    dmp = DMP(2, 5, start=[0.0, 0.0], goal=[1.0, 1.0], dtype=torch.float64)

    def coupling(t, x, xd):
        return x * (float("nan") if t >= 0.5 - 1e-9 else 0.0)

    def run():
        with torch.no_grad():
            return dmp(coupling=coupling)

    with pytest.raises(NonFiniteError, match=r"coupling returned NaN or inf at t = 0\.5\b"):
        run() if numpy_loop else _torch_loop(run)


def test_numpy_coupling_of_the_wrong_shape_is_refused() -> None:
    from torchdmp.exceptions import InvalidArgumentError

    class Bad:
        def __call__(self, t, x, xd):
            return torch.zeros_like(x)

        def numpy(self, t, x, xd):
            return np.zeros(5)

    with torch.no_grad(), pytest.raises(InvalidArgumentError, match="coupling"):
        DMP(2, 5)(coupling=Bad())


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_compiled_step_equals_the_numpy_step_bit_for_bit(dtype, monkeypatch) -> None:
    """The linear step as a numba kernel makes the numpy step's operations in its order."""
    if _stepping._step_kernel is None:
        pytest.skip("compiled kernels not in use")
    torch.manual_seed(4)
    dmp = DMP(3, 10, start=[0.1, 0.2, 0.3], goal=[1.0, 0.0, -0.5], dtype=dtype)
    theta = 30 * torch.randn(2, 3, 3, 10, dtype=dtype)
    goal = dmp.goal.detach() + 0.1 * torch.randn(3, dtype=dtype)  # broadcast over the batch
    with torch.no_grad():
        compiled = dmp(theta=theta, goal=goal, coupling=Field())
        monkeypatch.setattr(_stepping, "_step_kernel", None)
        numpy_step = dmp(theta=theta, goal=goal, coupling=Field())
    for name in FIELDS:
        assert torch.equal(getattr(compiled, name), getattr(numpy_step, name)), name
