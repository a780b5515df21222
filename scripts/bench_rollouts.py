"""Benchmark: batched torchdmp roll-outs and PI² updates vs movement_primitives (one at a time).

Measures, for a 7-D DMP with 10 basis functions and 300 steps (1 s at 300 Hz):
  * roll-outs per second of ``DMP.forward`` at K = 8, 64, 1000, 10000 (one batched call);
  * the time of one whole PI² update (sample, roll out, cost, step) at each K;
  * the same roll-out with movement_primitives' ``DMP.open_loop`` (one roll-out per call, its
    RK4 Cython stepper, integration step = 1/300 s), when that package is installed;
  * one PI² update of a two-primitive 3-D sequence with K = 8 (target: at most 10 ms).

Prints a table and writes JSON. Absolute times are noisy on shared machines; the ratios
within one run are the figures to quote.

    python scripts/bench_rollouts.py --out runs/bench_rollouts.json
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import numpy as np
import torch

from torchdmp import DMP, PI2, DMPSequence


def best_time(fn, repeats: int, min_time: float = 0.2) -> float:
    """Median seconds per call over ``repeats`` batches, each batch lasting ≥ ``min_time``."""
    fn()  # warm-up
    times = []
    for _ in range(repeats):
        n, start = 0, time.perf_counter()
        while True:
            fn()
            n += 1
            elapsed = time.perf_counter() - start
            if elapsed >= min_time:
                break
        times.append(elapsed / n)
    return float(np.median(times))


def torchdmp_rollout(k: int) -> tuple[float, float]:
    """(roll-outs per second, seconds per PI² update) for the 7-D DMP at batch K."""
    gen = torch.Generator().manual_seed(0)
    # 300 steps, as movement_primitives rolls out: no settling phase appended
    dmp = DMP(7, 10, duration=1.0, dt=1 / 300, settling_time=0.0, start=[0.0] * 7, goal=[1.0] * 7)
    theta = 10 * torch.randn(k, 7, 10, generator=gen)

    def rollout() -> None:
        with torch.no_grad():
            dmp(theta=theta)

    per_call = best_time(rollout, repeats=5)
    opt = PI2(
        dmp.pi2_groups(1.0, 0.02), n_rollouts=k, strategy="hierarchical", seed=0, control_cost=1e-6
    )

    def update() -> None:
        with torch.no_grad(), opt.explore():
            out = dmp()
        opt.step((out.velocities**2).sum(-1))

    return k / per_call, best_time(update, repeats=5)


def sequence_update_time() -> float:
    """Seconds per PI² update of a two-primitive 3-D sequence, K = 8, 100 steps each."""
    seq = DMPSequence(
        [DMP(3, 10, start=[0.0] * 3, goal=[0.5, 0.5, 0.0]), DMP(3, 10, goal=[1.0, 0.0, 0.0])]
    )
    opt = PI2(
        seq.pi2_groups(1.0, [0.02, 0.0]),
        n_rollouts=8,
        strategy="hierarchical",
        decay=0.95,
        control_cost=1e-6,
        seed=0,
    )

    def update() -> None:
        with torch.no_grad(), opt.explore():
            out = seq()
        imm = torch.stack([(p.velocities**2).sum(-1) for p in out.primitives], 1)
        opt.step(imm)

    return best_time(update, repeats=7)


def movement_primitives_rate() -> float | None:
    """Roll-outs per second of movement_primitives' open_loop, or None if not installed."""
    try:
        from movement_primitives.dmp import DMP as MPDMP
    except ImportError:
        return None
    dmp = MPDMP(n_dims=7, execution_time=1.0, dt=1 / 300, n_weights_per_dim=10, int_dt=1 / 300)
    dmp.configure(start_y=np.zeros(7), goal_y=np.ones(7))
    dmp.set_weights(np.random.default_rng(0).normal(0.0, 10.0, 70))
    return 1.0 / best_time(dmp.open_loop, repeats=5)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("runs/bench_rollouts.json"))
    parser.add_argument("--batches", type=int, nargs="+", default=[8, 64, 1000, 10000])
    args = parser.parse_args()

    mp_rate = movement_primitives_rate()
    rows = []
    for k in args.batches:
        rate, update = torchdmp_rollout(k)
        rows.append(
            {
                "K": k,
                "torchdmp_rollouts_per_s": rate,
                "pi2_update_ms": update * 1e3,
                "movement_primitives_rollouts_per_s": mp_rate,
                "speedup": None if mp_rate is None else rate / mp_rate,
            }
        )
    seq_ms = sequence_update_time() * 1e3

    print(
        f"torch {torch.__version__}, {torch.get_num_threads()} threads, "
        f"{platform.processor() or platform.machine()}"
    )
    print(
        f"{'K':>6} | {'torchdmp roll-outs/s':>20} | {'PI² update (ms)':>15} | "
        f"{'movement_primitives /s':>22} | {'ratio':>8}"
    )
    for r in rows:
        mp = "n/a" if mp_rate is None else f"{mp_rate:,.0f}"
        ratio = "n/a" if r["speedup"] is None else f"{r['speedup']:,.1f}x"
        print(
            f"{r['K']:>6} | {r['torchdmp_rollouts_per_s']:>20,.0f} | "
            f"{r['pi2_update_ms']:>15.2f} | {mp:>22} | {ratio:>8}"
        )
    print(f"two-primitive 3-D sequence, K = 8: {seq_ms:.2f} ms per PI² update (target <= 10 ms)")

    result = {
        "machine": {
            "cpus": os.cpu_count(),
            "threads": torch.get_num_threads(),
            "torch": torch.__version__,
            "python": platform.python_version(),
        },
        "dmp": {"n_dims": 7, "n_basis": 10, "steps": 300},
        "rows": rows,
        "sequence_update_ms": seq_ms,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    tmp = args.out.with_suffix(".tmp")
    tmp.write_text(json.dumps(result, indent=2))
    tmp.replace(args.out)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
