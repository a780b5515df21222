"""Benchmark: the phases of one PI² update, as ratios to their targets.

For the 7-D DMP with 10 basis functions and 300 steps of scripts/bench_rollouts.py
(float32, strategy "hierarchical", control cost 1e-6) at K = 8, 1000, 10000, and for the
two-primitive 3-D sequence at K = 8, the median time of:

  * explore: entering and leaving ``opt.explore()`` (drawing the noise, swapping the
    parameters), without a roll-out;
  * rollout: ``DMP.forward`` of the K noisy parameters (inside ``explore()``);
  * cost: the immediate costs, (velocities²).sum(-1);
  * step: ``opt.step(costs)`` (cost-to-go, probabilities, projected update, control cost,
    write-back, decay);
  * pi2: explore + step, the PI² side;
  * update: the whole update as scripts/bench_rollouts.py times it;
  * at K >= 1000, the step's floor: its two reproducible primitives alone, the exact
    float64 product (T, K) @ (K, D·B) of probabilities and noise and the reproducible exp
    of the (K, T) scaled costs.

Each phase is timed call by call (``time.perf_counter``), the median over the calls of a
time budget per phase. Absolute times are noisy on shared machines; quote medians of the same
run. Writes JSON (default runs/bench_pi2.json; runs/ is git-ignored).

    python scripts/bench_pi2.py --out runs/bench_pi2.json
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

#: targets in ms: (K, phase) -> target; the sequence under K = "sequence"
TARGETS: dict[tuple[int | str, str], float] = {
    (1000, "step"): 5.0,
    (10000, "step"): 50.0,
    ("sequence", "update"): 1.0,
}


def median_ms(
    fn: Callable[[], Any], budget_s: float, setup: Callable[[], Any] | None = None
) -> float:
    """Median milliseconds of ``fn()`` over the calls that fit into ``budget_s`` (at least 5;
    ``setup()`` runs untimed before each call)."""
    if setup is not None:
        setup()
    fn()  # warm-up
    times: list[float] = []
    end = time.perf_counter() + budget_s
    while len(times) < 5 or time.perf_counter() < end:
        if setup is not None:
            setup()
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return 1e3 * statistics.median(times)


def phases(model: Any, opt: Any, costs: Callable[[Any], Any], budget_s: float) -> dict:
    """Median ms of each phase of one update of ``model`` with ``opt``."""
    import torch

    def explore() -> None:
        with opt.explore():
            pass

    def rollout() -> None:
        with torch.no_grad():
            model()

    state: dict[str, Any] = {}

    def sample() -> None:
        with torch.no_grad(), opt.explore():
            state["out"] = model()
        state["costs"] = costs(state["out"])

    def update() -> None:
        with torch.no_grad(), opt.explore():
            out = model()
        opt.step(costs(out))

    out: dict[str, float] = {"explore": median_ms(explore, budget_s)}
    with opt.explore():
        out["rollout"] = median_ms(rollout, budget_s)
    sample()
    out["cost"] = median_ms(lambda: costs(state["out"]), budget_s)
    out["step"] = median_ms(lambda: opt.step(state["costs"]), budget_s, setup=sample)
    out["pi2"] = out["explore"] + out["step"]
    out["update"] = median_ms(update, budget_s)
    return out


def dmp_case(k: int) -> tuple[Any, Any, Callable[[Any], Any]]:
    """The 7-D DMP of scripts/bench_rollouts.py and its PI2 at batch K."""
    from bench_rollouts import make_dmp

    from torchdmp import PI2

    dmp = make_dmp()
    opt = PI2(
        dmp.pi2_groups(1.0, 0.02), n_rollouts=k, strategy="hierarchical", seed=0, control_cost=1e-6
    )
    return dmp, opt, lambda out: (out.velocities**2).sum(-1)


def step_floor(k: int, budget_s: float) -> dict[str, float]:
    """Median ms of the two reproducible primitives a shape update at batch K cannot do
    without (the 7-D DMP: D·B = 70 weights per roll-out, T = 300 samples): the exact
    product of the probabilities and the noise, (T, K) @ (K, D·B) in float64, and the
    reproducible exp of the (K, T) scaled costs. A step at K takes at least their sum."""
    import torch

    from torchdmp import reproducible as rp

    gen = torch.Generator().manual_seed(0)
    probabilities = torch.rand(300, k, dtype=torch.float64, generator=gen)
    noise = torch.randn(k, 70, dtype=torch.float64, generator=gen)
    costs = -10.0 * torch.rand(k, 300, dtype=torch.float64, generator=gen)
    out = {
        "exact_product": median_ms(lambda: rp.matmul(probabilities, noise), budget_s),
        "exp": median_ms(lambda: rp.exp(costs), budget_s),
    }
    out["sum"] = out["exact_product"] + out["exp"]
    return out


def first_construction_s() -> float:
    """Seconds of the first PI2(...) in a fresh process (torch and torchdmp imported)."""
    import subprocess
    import sys

    code = (
        "import time, torch\n"
        "from torchdmp import DMP, PI2\n"
        "dmp = DMP(2, 5)\n"
        "t = time.perf_counter()\n"
        "opt = PI2(dmp.pi2_groups(1.0, 0.1), n_rollouts=4, seed=0)\n"
        "opt.load_state_dict(opt.state_dict())\n"
        "print(time.perf_counter() - t)\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return float(done.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("runs/bench_pi2.json"))
    parser.add_argument("--batches", type=int, nargs="+", default=[8, 1000, 10000])
    parser.add_argument(
        "--budget", type=float, default=1.0, help="seconds of timed calls per phase (default 1)"
    )
    parser.add_argument("--threads", type=int, default=None, help="torch.set_num_threads")
    parser.add_argument("--no-sequence", action="store_true", help="skip the sequence case")
    args = parser.parse_args()

    import torch

    if args.threads is not None:
        torch.set_num_threads(args.threads)
    cases: list[tuple[int | str, tuple[Any, Any, Callable[[Any], Any]]]] = [
        (k, dmp_case(k)) for k in args.batches
    ]
    if not args.no_sequence:  # the two-primitive 3-D sequence of bench_rollouts.py, K = 8
        from bench_rollouts import sequence_case

        cases.append(("sequence", sequence_case()))
    rows = []
    for key, (model, opt, costs) in cases:
        ms = phases(model, opt, costs, args.budget)
        ratios = {
            phase: ms[phase] / target
            for (k, phase), target in TARGETS.items()
            if k == key and phase in ms
        }
        row = {"K": key, "ms": ms, "ratio_to_target": ratios}
        if isinstance(key, int) and key >= 1000:
            row["step_floor_ms"] = step_floor(key, args.budget)
        rows.append(row)
    first = first_construction_s()

    print(
        f"torch {torch.__version__}, {torch.get_num_threads()} threads, "
        f"{platform.processor() or platform.machine()}; median ms (ratio to target)"
    )
    names = ["explore", "rollout", "cost", "step", "pi2", "update"]
    print(f"{'K':>9} | " + " | ".join(f"{n:>14}" for n in names))
    for row in rows:
        cells = []
        for n in names:
            ratio = row["ratio_to_target"].get(n)
            cell = f"{row['ms'][n]:.3f}" + ("" if ratio is None else f" ({ratio:.2f})")
            cells.append(f"{cell:>14}")
        print(f"{row['K']!s:>9} | " + " | ".join(cells))
    for row in rows:
        floor = row.get("step_floor_ms")
        if floor is not None:
            target = TARGETS.get((row["K"], "step"))
            print(
                f"K = {row['K']}: step {row['ms']['step']:.1f} ms; its floor, the exact product "
                f"{floor['exact_product']:.1f} ms + the reproducible exp {floor['exp']:.1f} ms "
                f"= {floor['sum']:.1f} ms" + ("" if target is None else f" (target {target:g} ms)")
            )
    print(f"first PI2(...) in a fresh process: {first * 1e3:.1f} ms")

    result = {
        "machine": {
            "cpus": os.cpu_count(),
            "threads": torch.get_num_threads(),
            "torch": torch.__version__,
            "python": platform.python_version(),
            "load_average": os.getloadavg(),
        },
        "targets_ms": {f"{k}/{p}": t for (k, p), t in TARGETS.items()},
        "rows": rows,
        "first_construction_s": first,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    tmp = args.out.with_suffix(".tmp")
    tmp.write_text(json.dumps(result, indent=2))
    tmp.replace(args.out)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
