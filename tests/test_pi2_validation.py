"""PI² refuses configurations that cannot work, loads states all or nothing, skips updates
with too few valid roll-outs, prints readably, and its docstring example runs."""

from __future__ import annotations

import doctest
import io
import math
import warnings

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

import torchdmp.checkpoint
import torchdmp.pi2
from torchdmp import DMP, PI2, DMPSequence, reproducible
from torchdmp import pi2_updates as upd
from torchdmp.exceptions import InvalidArgumentError, NonFiniteError, TorchDMPWarning
from torchdmp.pi2 import PI2Result

F64 = torch.float64


def seq2(n_basis: int = 4, duration: float = 0.2) -> DMPSequence:
    return DMPSequence(
        [
            DMP(2, n_basis, duration=duration, start=[0.0, 0.0], goal=[0.5, 0.5], dtype=F64),
            DMP(2, n_basis, duration=duration, start=[0.5, 0.5], goal=[1.0, 1.0], dtype=F64),
        ]
    )


def groups(seq: DMPSequence, sigma_goal: float = 0.05) -> list[dict]:
    return seq.pi2_groups(1.0, sigma_goal)


def drop(key: str):
    def edit(gs: list[dict]) -> list[dict]:
        del gs[0][key]
        return gs

    return edit


def put(index: int, **values):
    def edit(gs: list[dict]) -> list[dict]:
        gs[index].update(values)
        return gs

    return edit


# (description, edit of the groups of a two-primitive sequence, constructor kwargs, word that
# the message must contain)
BAD_GROUPS = [
    ("no sigma", drop("sigma"), {}, "'sigma'"),
    ("no primitive", drop("primitive"), {}, "'primitive'"),
    ("no params", drop("params"), {}, "'params'"),
    ("no role", drop("role"), {}, "'role'"),
    ("unknown key", put(0, sigam=1.0), {}, "unknown keys"),
    ("decay 0", put(0, decay=0.0), {}, "decay"),
    ("decay 1.5", put(1, decay=1.5), {}, "decay"),
    ("decay nan", put(1, decay=float("nan")), {}, "decay"),
    ("negative control cost", put(0, control_cost=-1.0), {}, "control_cost"),
    ("primitive 1 twice", put(0, primitive=1), {}, "already has a shape group"),
    ("primitive gap", lambda gs: [put(2, primitive=2)(gs)[i] for i in (0, 1, 2)], {}, "gaps"),
    ("primitive -1", put(0, primitive=-1), {}, "primitive"),
    ("primitive 1.0", put(0, primitive=1.0), {}, "primitive"),
    ("primitive True", put(0, primitive=True), {}, "primitive"),
    ("sigma string", put(0, sigma="abc"), {}, "sigma"),
    ("sigma negative", put(1, sigma=-0.1), {}, "sigma"),
    ("sigma nan", put(1, sigma=float("nan")), {}, "sigma"),
    ("sigma wrong length", put(0, sigma=[1.0, 1.0, 1.0]), {}, "sigma"),
    ("two params", put(0, params=[torch.zeros(2, 4), torch.zeros(2, 4)]), {}, "exactly one"),
    ("int params", put(1, params=[torch.zeros(2, dtype=torch.int64)]), {}, "floating"),
    ("activations wrong width", put(0, activations=torch.ones(20, 5)), {}, "activations"),
    ("activations nan", put(0, activations=torch.full((20, 4), float("nan"))), {}, "finite"),
    ("activations zero row", put(0, activations=torch.zeros(20, 4)), {}, "zero"),
    ("goal with activations", put(1, activations=torch.ones(20, 4)), {}, "only shape"),
    (
        "goal strategy, no goal sigma",
        lambda gs: put(1, sigma=0.0)(put(3, sigma=0.0)(gs)),
        {"strategy": "goal"},
        "nothing",
    ),
    (
        "shape strategy, no shape sigma",
        lambda gs: [put(0, sigma=0.0)(put(2, sigma=0.0)(gs))][0],
        {"strategy": "shape"},
        "nothing",
    ),
    ("seed string", None, {"seed": "abc"}, "seed"),
    ("seed float", None, {"seed": 1.7}, "seed"),
    ("seed negative", None, {"seed": -1}, "seed"),
    ("seed bool", None, {"seed": True}, "seed"),
    ("K = 1", None, {"n_rollouts": 1}, "n_rollouts"),
    ("K float", None, {"n_rollouts": 4.0}, "n_rollouts"),
    ("unknown strategy", None, {"strategy": "random"}, "strategy"),
    ("unhashable strategy", None, {"strategy": ["shape"]}, "strategy"),
    ("eliteness 0", None, {"eliteness": 0.0}, "eliteness"),
    ("eliteness inf", None, {"eliteness": math.inf}, "eliteness"),
    ("decay 0", None, {"decay": 0.0}, "decay"),
    ("control cost nan", None, {"control_cost": math.nan}, "control_cost"),
    ("min_valid 0", None, {"min_valid": 0}, "min_valid"),
    ("min_valid > K", None, {"n_rollouts": 4, "min_valid": 5}, "min_valid"),
]


@pytest.mark.parametrize(
    ("edit", "kwargs", "word"), [c[1:] for c in BAD_GROUPS], ids=[c[0] for c in BAD_GROUPS]
)
def test_unworkable_configurations_are_refused(edit, kwargs, word) -> None:
    gs = groups(seq2())
    if edit is not None:
        gs = edit(gs)
    with pytest.raises(InvalidArgumentError, match=word):
        PI2(gs, **{"n_rollouts": 4, **kwargs})


@pytest.mark.parametrize(
    "params",
    [torch.zeros(3), {"params": [torch.zeros(3)]}, [], 5, "abc", [torch.zeros(3)]],
    ids=["tensor", "dict", "empty", "int", "str", "list of tensors"],
)
def test_params_that_are_not_a_list_of_groups_are_refused(params) -> None:
    with pytest.raises(InvalidArgumentError, match=r"params|role|group"):
        PI2(params, n_rollouts=4)


def test_the_same_tensor_in_two_groups_is_refused() -> None:
    seq = seq2()
    gs = groups(seq)
    gs[3]["params"] = gs[1]["params"]
    with pytest.raises(InvalidArgumentError, match="same tensor"):
        PI2(gs, n_rollouts=4)


@pytest.mark.parametrize("strategy", ["greedy", "hierarchical"])
def test_goal_learning_without_goal_noise_warns(strategy: str) -> None:
    with pytest.warns(TorchDMPWarning, match="goals stay fixed"):
        PI2(groups(seq2(), sigma_goal=0.0), n_rollouts=4, strategy=strategy)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        PI2(groups(seq2(), sigma_goal=0.0), n_rollouts=4, strategy="shape")  # nothing to say


@settings(max_examples=40, deadline=None)
@given(
    st.one_of(
        st.floats(max_value=-1e-12, allow_nan=False),
        st.sampled_from([math.nan, math.inf, -math.inf]),
    )
)
def test_any_negative_or_non_finite_sigma_is_refused(sigma: float) -> None:
    gs = groups(seq2())
    gs[0]["sigma"] = sigma
    with pytest.raises(InvalidArgumentError, match="sigma"):
        PI2(gs, n_rollouts=4)


@settings(max_examples=30, deadline=None)
@given(st.integers(min_value=0, max_value=2**64 - 1))
def test_every_integer_seed_in_range_is_accepted_and_reproducible(seed: int) -> None:
    a = PI2(groups(seq2()), n_rollouts=3, seed=seed).sample()
    b = PI2(groups(seq2()), n_rollouts=3, seed=seed).sample()
    assert all(torch.equal(x, y) for x, y in zip(a, b, strict=True))


# ------------------------------------------------------------------ load_state_dict
def trained(seq: DMPSequence, **kwargs) -> PI2:
    opt = PI2(groups(seq), **{"n_rollouts": 4, "seed": 3, **kwargs})
    for _ in range(2):
        with opt.explore():
            out = seq()
        imm = torch.stack([(p.positions**2).sum(-1) for p in out.primitives], 1)
        opt.step(imm)
    return opt


def saved(opt: PI2) -> dict:
    buf = io.BytesIO()
    torch.save(opt.state_dict(), buf)
    buf.seek(0)
    return torch.load(buf, weights_only=False)


@pytest.mark.parametrize(
    ("target", "word"),
    [
        (lambda: PI2(groups(seq2(n_basis=5)), n_rollouts=4), "n_basis"),
        (lambda: PI2(groups(seq2(duration=0.3)), n_rollouts=4), "activations"),
        (lambda: PI2(groups(seq2()), n_rollouts=5), "n_rollouts: saved 4, this optimizer 5"),
        (lambda: PI2(groups(seq2()), n_rollouts=4, strategy="greedy"), "strategy"),
        (lambda: PI2(groups(seq2()), n_rollouts=4, eliteness=5.0), "eliteness"),
        (lambda: PI2(groups(seq2())[:2], n_rollouts=4), "parameter groups: saved 4"),
    ],
    ids=["other n_basis", "other T", "other K", "other strategy", "other h", "fewer groups"],
)
def test_a_state_of_another_model_or_optimizer_is_refused(target, word) -> None:
    state = saved(trained(seq2()))
    opt = target()
    sigma_before = [g["sigma"].clone() for g in opt.param_groups]
    with pytest.raises(InvalidArgumentError, match=word):
        opt.load_state_dict(state)
    assert opt.updates == 0
    assert all(
        torch.equal(a, g["sigma"]) for a, g in zip(sigma_before, opt.param_groups, strict=True)
    )


def test_a_bad_state_leaves_the_optimizer_untouched() -> None:
    state = saved(trained(seq2()))
    state["param_groups"][0]["sigma"] = torch.tensor([7.0, 7.0], dtype=F64)
    state["param_groups"][3]["sigma"] = torch.tensor([-1.0, 0.0], dtype=F64)  # invalid
    opt = PI2(groups(seq2()), n_rollouts=4, seed=0)
    generator = opt._generator.get_state()
    with pytest.raises(InvalidArgumentError, match="sigma"):
        opt.load_state_dict(state)
    assert opt.param_groups[0]["sigma"].tolist() == [1.0, 1.0]  # not half replaced
    assert torch.equal(opt._generator.get_state(), generator)


@pytest.mark.parametrize(
    ("edit", "word"),
    [
        (lambda s: s["pi2"].update(strategy="random"), "strategy"),
        (lambda s: s["pi2"].update(n_rollouts=1), "n_rollouts"),
        (lambda s: s["pi2"].update(updates=-2), "updates"),
        (lambda s: s["pi2"].update(generator=torch.zeros(3, dtype=torch.uint8)), "generator"),
        (lambda s: s["pi2"].pop("generator"), "lacks"),
        (lambda s: s.pop("pi2"), "pi2"),
        (lambda s: s.update(param_groups="x"), "param_groups"),
    ],
    ids=["strategy", "K=1", "updates", "generator", "no generator", "no pi2", "groups"],
)
def test_malformed_states_are_refused(edit, word) -> None:
    state = saved(trained(seq2()))
    edit(state)
    opt = PI2(groups(seq2()), n_rollouts=4, seed=0)
    with pytest.raises(InvalidArgumentError, match=word):
        opt.load_state_dict(state)


def test_a_state_restores_sigma_and_counters_but_never_k() -> None:
    a = trained(seq2(), decay=0.5)
    b = PI2(groups(seq2()), n_rollouts=4, decay=0.9, seed=0)
    b.load_state_dict(saved(a))
    assert b.updates == 2 and b.n_rollouts == 4
    assert b.param_groups[0]["decay"] == 0.5  # per-group hyper-parameters are restored
    torch.testing.assert_close(
        b.current_sigma(b.param_groups[0]), torch.full((2,), 0.25, dtype=F64)
    )


# ------------------------------------------------------------------ too few valid roll-outs
def test_an_update_with_too_few_valid_rollouts_is_skipped() -> None:
    seq = seq2()
    opt = PI2(groups(seq), n_rollouts=5, seed=0, decay=0.5)  # min_valid = 2
    before = [p.detach().clone() for p in seq.parameters()]
    with opt.explore():
        out = seq()
    imm = torch.stack([(p.positions**2).sum(-1) for p in out.primitives], 1)
    imm[1:] = float("nan")  # one valid roll-out of five
    with pytest.warns(TorchDMPWarning, match="only 1 of 5 roll-outs"):
        result = opt.step(imm)
    assert result.skipped and result.n_invalid == 4
    assert all(torch.equal(a, b) for a, b in zip(before, seq.parameters(), strict=True))
    assert opt.updates == 0 and opt.skipped_steps == 1
    assert opt.current_sigma(opt.param_groups[0]).tolist() == [1.0, 1.0]  # not decayed
    with pytest.raises(Exception, match="pending sample"):  # the sample was consumed
        opt.step(imm)
    # two valid roll-outs: a real update
    with opt.explore():
        out = seq()
    imm = torch.stack([(p.positions**2).sum(-1) for p in out.primitives], 1)
    imm[2:] = float("nan")
    result = opt.step(imm)
    assert not result.skipped and opt.updates == 1
    assert any(not torch.equal(a, b) for a, b in zip(before, seq.parameters(), strict=True))
    # none valid: still an error, nothing changes
    with opt.explore():
        seq()
    with pytest.raises(NonFiniteError, match="every roll-out"):
        opt.step(torch.full_like(imm, float("nan")))


def test_min_valid_one_keeps_the_old_behaviour() -> None:
    seq = seq2()
    opt = PI2(groups(seq), n_rollouts=4, seed=0, min_valid=1)
    with opt.explore():
        out = seq()
    imm = torch.stack([(p.positions**2).sum(-1) for p in out.primitives], 1)
    imm[1:] = float("nan")
    assert not opt.step(imm).skipped and opt.updates == 1


# ------------------------------------------------------------------ printing and docs
def test_reprs_are_short_and_informative() -> None:
    seq = DMPSequence([DMP(7, 20, dt=1 / 300, duration=2.5), DMP(7, 20, dt=1 / 300)])
    opt = PI2(seq.pi2_groups(1.0, 0.02), n_rollouts=5, strategy="shape", seed=0)
    text = repr(opt)
    assert len(text) < 800, len(text)
    assert "strategy='shape'" in text and "n_rollouts=5" in text
    assert "group 1: goal of primitive 0" in text and "not explored" in text
    assert seq[0].n_samples == 1125  # 2.5 s of movement and 1.25 s of settling at 300 Hz
    assert "T=1125" in text  # the activations are summarised, not printed
    with opt.explore():
        out = seq()
    result = opt.step([(p.positions**2).sum(-1) for p in out.primitives])
    line = repr(result)
    assert line.startswith("PI2Result(K=5, D=2") and len(line) < 300
    assert f"n_invalid={result.n_invalid}" in line and "skipped=False" in line


@pytest.mark.parametrize("module", [torchdmp.pi2, torchdmp.checkpoint], ids=lambda m: m.__name__)
def test_doctests(module) -> None:
    result = doctest.testmod(module, optionflags=doctest.ELLIPSIS)
    assert result.failed == 0
    if module is torchdmp.pi2:
        assert result.attempted >= 5  # the class example really ran


# ------------------------------------------------------------------ costs that overflow
def _step_with(first_cost: torch.Tensor) -> tuple[PI2Result, list[torch.Tensor]]:
    """One update of a fresh sequence in which roll-out 0's immediate costs are replaced."""
    seq = seq2()
    opt = PI2(groups(seq), n_rollouts=5, seed=11)
    with opt.explore():
        out = seq()
    imm = torch.stack([(p.positions**2).sum(-1) for p in out.primitives], 1)  # (K, D, T)
    imm[0] = first_cost
    result = opt.step(imm)
    return result, [p.detach().clone() for p in seq.parameters()]


def test_a_cost_to_go_that_overflows_only_drops_that_rollout() -> None:
    """Roll-out 0 costs 1e308 at two steps (finite, but its cost-to-go is inf): it gets
    weight 0, exactly as if its cost were inf, instead of making the whole step fail."""
    n = seq2()[0].n_samples
    huge = torch.zeros(2, n, dtype=F64)
    huge[0, :2] = 1e308
    result, params = _step_with(huge)
    inf = torch.zeros(2, n, dtype=F64)
    inf[0, 0] = math.inf
    reference, expected = _step_with(inf)
    assert result.n_invalid == reference.n_invalid == 1 and not result.skipped
    assert (result.weights[0] == 0).all() and (result.goal_weights[0] == 0).all()
    torch.testing.assert_close(result.weights, reference.weights, atol=0, rtol=0)
    assert all(torch.equal(a, b) for a, b in zip(params, expected, strict=True))
    # one 1e308 that does not overflow keeps the roll-out: it is just the worst one
    single = torch.zeros(2, n, dtype=F64)
    single[0, 0] = 1e308
    kept, _ = _step_with(single)
    assert kept.n_invalid == 0 and float(kept.weights[0, 0]) < 1e-4  # primitive 0


def test_costs_that_overflow_across_primitives_drop_the_rollout() -> None:
    """1e308 in each of the two primitives: finite per primitive, inf over the sequence
    (the goal cost of Eq. 20 sums them)."""
    n = seq2()[0].n_samples
    both = torch.zeros(2, n, dtype=F64)
    both[:, 0] = 1e308
    result, _ = _step_with(both)
    assert result.n_invalid == 1 and (result.goal_weights[0] == 0).all()


def _weights_before(costs: torch.Tensor, h: float) -> torch.Tensor:
    """Eq. 9 as written before the overflow-safe form (all roll-outs valid), with the
    reproducible softmax that eliteness_weights uses."""
    lo, hi = costs.amin(0), costs.amax(0)
    return reproducible.softmax(-h * (costs - lo) / (hi - lo).clamp_min(1e-10), dim=0)


def test_eliteness_weights_are_unchanged_bit_for_bit_and_cannot_overflow() -> None:
    gen = torch.Generator().manual_seed(0)
    for scale in (1e-12, 1.0, 1e6):
        costs = scale * torch.randn(16, 3, 40, generator=gen, dtype=F64).exp()
        assert torch.equal(upd.eliteness_weights(costs, 10.0), _weights_before(costs, 10.0))
    costs = torch.tensor([-1e308, 1e308, 0.0], dtype=F64)
    weights = upd.eliteness_weights(costs, 10.0)
    assert bool(torch.isfinite(_weights_before(costs, 10.0)).all()) is False  # the defect
    torch.testing.assert_close(weights, _weights_before(costs / 1e300, 10.0), atol=1e-15, rtol=0)


# ------------------------------------------------------------------ cached bases
def test_new_or_changed_activations_are_used_by_the_next_step() -> None:
    """PI2 caches the basis constants of each shape group; replacing the group's activations
    or changing them in place invalidates the cache."""

    def run(between) -> torch.Tensor:
        dmp = DMP(2, 4, duration=0.2, start=[0.0, 0.0], goal=[1.0, 1.0], dtype=F64)
        opt = PI2(dmp.pi2_groups(1.0, 0.0), n_rollouts=4, strategy="shape", seed=0)
        group = opt.param_groups[0]
        group["activations"] = group["activations"].clone()  # not shared with the DMP
        with opt.explore():
            out = dmp()
        opt.step((out.positions**2).sum(-1))  # fills the cache
        between(group)
        with opt.explore():
            out = dmp()
        opt.step((out.positions**2).sum(-1))
        return dmp.theta.detach().clone()

    def replace(group: dict) -> None:
        group["activations"] = group["activations"].flip(0).clone()

    def in_place(group: dict) -> None:
        act = group["activations"]
        act.copy_(act.flip(0))

    unchanged = run(lambda group: None)
    replaced = run(replace)
    assert not torch.equal(unchanged, replaced)
    assert torch.equal(run(in_place), replaced)
