"""Time and peak memory of DMP construction against the number of samples T.

Each measurement runs in a fresh Python process, so that its peak resident memory (the
high-water mark ``ru_maxrss``) is its own: the figure reported is that peak minus the
resident memory just before the construction (after importing torch and building a small
DMP once). ``--reference-up-to`` also measures the former construction, the (2, T, T)
kernels of :func:`torchdmp.integrator.response_kernels` times the basis, up to that T (it
needs 2·8·T² bytes: 1.6 GB at T = 10⁴).

    python scripts/bench_construction.py                      # T = 1e3, 1e4, 1e5
    python scripts/bench_construction.py --sizes 1000 20000 --threads 1
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time


def _peak_rss() -> int:
    """Peak resident memory of this process in bytes (Linux reports kB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024


def child(n_samples: int, method: str, threads: int | None) -> dict:
    import torch

    from torchdmp import DMP, integrator

    if threads:
        torch.set_num_threads(threads)
    dt = 1.5 / n_samples  # duration 1 s + settling 0.5 s
    DMP(7, 10, dt=0.01)  # warm up (first-call costs of torch)
    before = _peak_rss()
    start = time.perf_counter()
    if method == "new":
        dmp = DMP(7, 10, dt=dt, dtype=torch.float64)
        assert dmp.n_samples == n_samples
        kept = sum(b.numel() * b.element_size() for b in dmp.buffers())
    else:  # the former construction: (2, T, T) kernels, then kernels.forced @ basis
        dmp = DMP(7, 10, dt=0.01)
        steps = integrator.step_matrices(dmp.alpha, dmp.beta, dmp.tau, dt)
        kernels = integrator.response_kernels(steps, n_samples)
        basis = torch.rand(n_samples, 10, dtype=torch.float64)
        forced = kernels.forced @ basis
        kept = forced.numel() * 8 + kernels.forced.numel() * 8
    seconds = time.perf_counter() - start
    return {
        "T": n_samples,
        "method": method,
        "seconds": seconds,
        "peak_extra_MB": (_peak_rss() - before) / 1e6,
        "kept_MB": kept / 1e6,
        "threads": torch.get_num_threads(),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[1000, 10_000, 100_000])
    parser.add_argument("--reference-up-to", type=int, default=3000)
    parser.add_argument("--threads", type=int, default=None, help="torch threads (default all)")
    parser.add_argument("--child", nargs=2, metavar=("T", "METHOD"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        print(json.dumps(child(int(args.child[0]), args.child[1], args.threads)))
        return
    print(f"{'T':>8} {'method':>14} {'seconds':>9} {'peak MB':>9} {'kept MB':>9} {'threads':>7}")
    for n in args.sizes:
        methods = ["new"] + (["old (2,T,T)"] if n <= args.reference_up_to else [])
        for method in methods:
            cmd = [sys.executable, __file__, "--child", str(n), method.split()[0]]
            if args.threads:
                cmd += ["--threads", str(args.threads)]
            row = json.loads(subprocess.run(cmd, check=True, capture_output=True).stdout)
            print(
                f"{row['T']:>8} {method:>14} {row['seconds']:>9.3f} {row['peak_extra_MB']:>9.1f} "
                f"{row['kept_MB']:>9.1f} {row['threads']:>7}"
            )


if __name__ == "__main__":
    main()
