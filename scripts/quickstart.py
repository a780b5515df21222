"""The README's quickstart: PI² learns to pass a via-point with a 2-D DMP (runs in ~1 s)."""

import torch

from torchdmp import DMP, PI2

dmp = DMP(n_dims=2, n_basis=10, start=[0.0, 0.0], goal=[1.0, 1.0], forcing_gain=156.25)
opt = PI2(dmp.pi2_groups(sigma_shape=1.0), n_rollouts=8, strategy="shape", decay=0.95, seed=0)
via, i = torch.tensor([0.2, 0.8]), 50  # pass (0.2, 0.8) at t = 0.5 s


def cost(rollout):  # immediate cost of each roll-out and time step, (K, T)
    c = 1e-3 * (rollout.velocities**2).sum(-1)
    c[:, i] += 1e3 * (rollout.positions[:, i] - via).norm(dim=-1)
    return c


for update in range(50):
    with opt.explore():  # θ now holds K = 8 noisy copies, (8, 2, 10)
        rollout = dmp()  # all eight roll-outs in one call
    result = opt.step(cost(rollout))
    if update % 10 == 0:
        print(f"update {update:2d}: mean cost {result.total_costs.mean():8.2f}")

print(f"distance to the via-point: {(dmp().positions[i] - via).norm():.4f} m")
