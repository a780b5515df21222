"""Benchmark for one short run on a GPU: roll-outs and PI² updates at K = 10⁴ … 10⁶.

Same DMP as ``scripts/bench_rollouts.py`` (7-D, 10 basis functions, 300 steps, float32). Per
batch size K it measures, on ``--device`` (default ``cuda``):

* roll-outs per second of one batched ``DMP.forward`` call, timed with CUDA events after a
  warm-up, beside the device's copy floor (four (K, T, D) ``copy_`` calls);
* one whole PI² update (explore, roll out, cost, step), in milliseconds;
* the peak memory of each (``torch.cuda.max_memory_allocated``).

A K whose roll-out does not fit is recorded as skipped with the reason (torchdmp refuses it
with :class:`~torchdmp.exceptions.InsufficientMemoryError` before allocating). The JSON is
rewritten after every measurement, so a run stopped by ``--timeout`` (or by the device's time
limit) keeps what it measured. On a machine without a GPU, ``--device cpu`` runs the same code
(small K), which is how the test suite checks this script.

    python scripts/bench_gpu.py --out runs/bench_gpu.json --timeout 240
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # imported lazily, so that --help is instant
    import torch

    from torchdmp import DMP

N_DIMS, N_BASIS, STEPS = 7, 10, 300


def synchronize(device: torch.device) -> None:
    import torch

    if device.type == "cuda":
        torch.cuda.synchronize(device)


def seconds_per_call(fn: Callable[[], object], device: torch.device, repeats: int) -> float:
    """Median seconds per call of ``fn`` over ``repeats`` calls, after one warm-up call."""
    fn()
    synchronize(device)
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        synchronize(device)
        times.append(time.perf_counter() - start)
    times.sort()
    return times[len(times) // 2]


def rollout_figures(dmp: DMP, k: int, device: torch.device, repeats: int) -> dict:
    """Roll-outs per second at batch ``k`` and the copy floor of their outputs."""
    import torch

    gen = torch.Generator(device=device).manual_seed(0)
    theta = 10 * torch.randn(k, N_DIMS, N_BASIS, generator=gen, device=device)
    with torch.no_grad():
        rollout = seconds_per_call(lambda: dmp(theta=theta), device, repeats)
    src = torch.empty(k, STEPS, N_DIMS, device=device)
    outs = [torch.empty_like(src) for _ in range(4)]

    def copy_floor() -> None:
        for out in outs:
            out.copy_(src)

    floor = seconds_per_call(copy_floor, device, repeats)
    return {
        "rollouts_per_s": k / rollout,
        "rollout_ms": 1e3 * rollout,
        "copy_floor_rollouts_per_s": k / floor,
        "floor_share": floor / rollout,
    }


def measure(k: int, device: torch.device, repeats: int) -> dict:
    import torch

    from torchdmp import DMP, PI2
    from torchdmp.exceptions import InsufficientMemoryError

    if device.type == "cuda":
        torch.cuda.empty_cache()
        torch.cuda.reset_peak_memory_stats(device)
    dmp = DMP(
        N_DIMS,
        N_BASIS,
        duration=1.0,
        dt=1 / STEPS,
        settling_time=0.0,
        start=[0.0] * N_DIMS,
        goal=[1.0] * N_DIMS,
        device=device,
    )
    row: dict = {"K": k}
    try:
        row.update(rollout_figures(dmp, k, device, repeats))  # frees its tensors on return
        opt = PI2(
            dmp.pi2_groups(1.0, 0.02),
            n_rollouts=k,
            strategy="hierarchical",
            seed=0,
            control_cost=1e-6,
        )

        def update() -> None:
            with torch.no_grad(), opt.explore():
                out = dmp()
            opt.step((out.velocities**2).sum(-1))

        row["pi2_update_ms"] = 1e3 * seconds_per_call(update, device, max(3, repeats // 2))
    except (InsufficientMemoryError, torch.OutOfMemoryError) as err:
        row["skipped"] = f"{type(err).__name__}: {err}"
    if device.type == "cuda":
        row["peak_memory_bytes"] = torch.cuda.max_memory_allocated(device)
    return row


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__.splitlines()[0],
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    parser.add_argument("--out", type=Path, default=Path("runs/bench_gpu.json"), help="JSON output")
    parser.add_argument("--device", default="cuda", help="torch device")
    parser.add_argument(
        "--batches",
        type=int,
        nargs="+",
        default=[10_000, 100_000, 300_000, 1_000_000],
        help="batch sizes K",
    )
    parser.add_argument("--repeats", type=int, default=10, help="timed calls per figure")
    parser.add_argument(
        "--timeout",
        type=float,
        default=300.0,
        help="start no new K after this many seconds (the first K is always measured)",
    )
    args = parser.parse_args()
    if any(k < 1 for k in args.batches):
        parser.error(f"--batches must be integers >= 1, got {args.batches}")
    if args.repeats < 1:
        parser.error(f"--repeats must be >= 1, got {args.repeats}")
    if args.timeout <= 0:
        parser.error(f"--timeout must be > 0, got {args.timeout}")

    import torch

    try:
        device = torch.device(args.device)
        torch.empty(0, device=device)
    except (RuntimeError, AssertionError) as err:
        parser.error(f"--device {args.device!r} is not available here ({err})")
    start = time.monotonic()
    result = {
        "machine": {
            "device": torch.cuda.get_device_name(device) if device.type == "cuda" else "cpu",
            "torch": torch.__version__,
            "cuda": torch.version.cuda,
            "cpus": os.cpu_count(),
            "python": platform.python_version(),
        },
        "dmp": {"n_dims": N_DIMS, "n_basis": N_BASIS, "steps": STEPS, "dtype": "float32"},
        "rows": [],
        "complete": False,
    }

    def write() -> None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        tmp = args.out.with_name(args.out.name + ".tmp")
        tmp.write_text(json.dumps(result, indent=2))
        tmp.replace(args.out)

    for k in args.batches:
        if result["rows"] and time.monotonic() - start > args.timeout:
            result["stopped"] = f"--timeout {args.timeout:g} s reached before K = {k}"
            break
        row = measure(k, device, args.repeats)
        result["rows"].append(row)
        write()
        if "skipped" in row:
            print(f"K = {k:>9,}: skipped ({row['skipped'][:120]})", flush=True)
        else:
            print(
                f"K = {k:>9,}: {row['rollouts_per_s']:>14,.0f} roll-outs/s "
                f"({row['floor_share']:.0%} of the copy floor), "
                f"PI² update {row['pi2_update_ms']:.2f} ms",
                flush=True,
            )
    else:
        result["complete"] = True
    write()
    print(f"wrote {args.out}", file=sys.stderr)


if __name__ == "__main__":
    main()
