"""The fingerprints of both reproductions: one hash under every emulated CPU and thread count.

Each setting changes what a library picks by CPU: MKL's code path (``MKL_CBWR``), numba's
target (``NUMBA_CPU_NAME``), ATen's vector width (``ATEN_CPU_CAPABILITY``), and the thread
count. Every combination runs both fingerprints in a fresh process; all must print the same
two hashes. Within a fingerprint, the noise-free policy is also checked to cost the same
alone and as a member of batches of 3 and 5.
"""

from __future__ import annotations

import itertools
import os
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor

import pytest

pytest.importorskip("mujoco")

from torchdmp.tasks import fingerprint as fp
from torchdmp.tasks.viapoint import ViapointConfig, ViapointTask

SCRIPT = """
from torchdmp.tasks.fingerprint import fingerprint
from torchdmp.tasks.pick_and_place import PickAndPlaceConfig, PickAndPlaceTask
from torchdmp.tasks.viapoint import ViapointConfig, ViapointTask
import torch
print(torch.get_num_threads(), torch.backends.cpu.get_cpu_capability())
print(fingerprint(ViapointTask(ViapointConfig())).digest)
print(fingerprint(PickAndPlaceTask(PickAndPlaceConfig())).digest)
"""

SETTINGS = {
    "MKL_CBWR": (None, "COMPATIBLE", "AVX2"),
    "NUMBA_CPU_NAME": (None, "generic"),
    "ATEN_CPU_CAPABILITY": (None, "default"),
    "OMP_NUM_THREADS": ("1", "2"),
}


def _run(combo: tuple[str | None, ...]) -> tuple[dict[str, str | None], list[str]]:
    env = {k: v for k, v in os.environ.items() if k not in SETTINGS}
    chosen = dict(zip(SETTINGS, combo, strict=True))
    env.update({k: v for k, v in chosen.items() if v is not None})
    out = subprocess.run(
        [sys.executable, "-c", SCRIPT], env=env, capture_output=True, text=True, timeout=600
    )
    assert out.returncode == 0, f"{chosen}: {out.stderr[-2000:]}"
    return chosen, out.stdout.split()


@pytest.mark.slow
def test_both_fingerprints_are_the_same_under_every_cpu_setting() -> None:
    combos = list(itertools.product(*SETTINGS.values()))
    with ThreadPoolExecutor(max_workers=2) as pool:
        results = list(pool.map(_run, combos))
    capabilities = {r[1][1] for r in results}
    threads = {r[1][0] for r in results}
    assert "DEFAULT" in capabilities and len(capabilities) >= 1
    assert threads == {"1", "2"}
    digests = {tuple(r[1][2:]) for r in results}
    assert len(digests) == 1, "\n".join(f"{c}: {d[2:]}" for c, d in results)


def test_fingerprint_detects_a_batch_dependent_cost() -> None:
    """A task whose costs depend on the batch (here: on the batch mean) is refused."""

    class BatchDependent(ViapointTask):
        def rollout_costs(self, sequence):  # type: ignore[no-untyped-def]
            immediate, terminal = super().rollout_costs(sequence)
            return immediate + 1e-12 * immediate.mean(0), terminal

    with pytest.raises(fp.BatchDependenceError, match="member 5 of a batch of 5"):
        fp.fingerprint(BatchDependent(ViapointConfig()))


def test_fingerprint_changes_with_the_policy() -> None:
    base = fp.fingerprint(ViapointTask(ViapointConfig()))
    moved = fp.fingerprint(ViapointTask(ViapointConfig(sigma_shape=0.5)))
    again = fp.fingerprint(ViapointTask(ViapointConfig()))
    assert base.digest == again.digest
    assert moved.digest != base.digest
    assert base.rollouts == 1 + sum(k + 1 for k in fp.BATCH_SIZES)
