"""TensorBoard monitoring: the tags, steps and values in the event file; PNG images."""

from __future__ import annotations

import io

import numpy as np
import pytest
import torch

from torchdmp import PI2
from torchdmp.monitor import TensorBoardMonitor, encode_png

pytest.importorskip("tensorboard")


def _events(folder):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(str(folder), size_guidance={"images": 0, "scalars": 0})
    acc.Reload()
    return acc


def _decode(png: bytes) -> np.ndarray:
    from PIL import Image

    return np.asarray(Image.open(io.BytesIO(png)))


@pytest.mark.parametrize("channels", [3, 4])
def test_encode_png_round_trips(channels: int) -> None:
    image = np.random.default_rng(0).integers(0, 256, (37, 53, channels), dtype=np.uint8)
    png = encode_png(image)
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    assert np.array_equal(_decode(png), image)
    with pytest.raises(ValueError, match="image"):
        encode_png(image[..., 0])


def test_scalars_images_and_figures_reach_the_event_file(tmp_path) -> None:
    from matplotlib.figure import Figure

    image = np.random.default_rng(1).integers(0, 256, (20, 30, 3), dtype=np.uint8)
    fig = Figure(figsize=(2, 1), dpi=50)
    fig.add_subplot().plot([0, 1], [1, 0])
    monitor = TensorBoardMonitor(tmp_path)
    monitor.log_scalars(0, {"a/x": 1.5, "a/y": 2})
    monitor.log_evaluation(1, {"total": 3.25, "viapoint_dmp1": 0.5})
    monitor.log_image("img", image, 2)
    monitor.log_figure("fig", fig, 3)
    monitor.close()
    acc = _events(tmp_path)
    scalars = {t: [(e.step, e.value) for e in acc.Scalars(t)] for t in acc.Tags()["scalars"]}
    assert scalars == {
        "a/x": [(0, 1.5)],
        "a/y": [(0, 2.0)],
        "eval/total": [(1, 3.25)],
        "eval/viapoint_dmp1": [(1, 0.5)],
    }
    (logged,) = acc.Images("img")
    assert (logged.step, logged.width, logged.height) == (2, 30, 20)
    assert np.array_equal(_decode(logged.encoded_image_string), image)
    (figure,) = acc.Images("fig")
    assert (figure.step, figure.width, figure.height) == (3, 100, 50)


def test_log_update_writes_every_statistic_at_its_step(tmp_path) -> None:
    from torchdmp.tasks.viapoint import ViapointConfig, ViapointTask

    task = ViapointTask(ViapointConfig())
    sequence = task.make_sequence()
    opt = PI2(task.pi2_groups(sequence), n_rollouts=4, strategy="hierarchical", seed=0)
    monitor = TensorBoardMonitor(tmp_path)
    for step in (1, 2):
        with opt.explore():
            immediate, _ = task.rollout_costs(sequence)
        result = opt.step(immediate)
        monitor.log_update(step, result, opt, evaluation={"total": float(step)})
    monitor.close()
    acc = _events(tmp_path)
    expected = {
        "eval/total",
        *(f"rollouts/cost_{s}" for s in ("mean", "min", "max", "std")),
        *(f"exploration/sigma_{r}_dmp{d}" for r in ("shape", "goal") for d in (1, 2)),
        "pi2/effective_sample_size_dmp1",
        "pi2/effective_sample_size_dmp2",
        "pi2/n_invalid_rollouts",
        "pi2/skipped_steps",
    }
    assert set(acc.Tags()["scalars"]) == expected
    for tag in expected:
        assert [e.step for e in acc.Scalars(tag)] == [1, 2], tag
    costs = result.total_costs
    assert acc.Scalars("rollouts/cost_mean")[-1].value == pytest.approx(float(costs.mean()))
    assert acc.Scalars("rollouts/cost_std")[-1].value == pytest.approx(float(costs.std()))
    sigma = float(torch.as_tensor(result.sigma[0]).max())
    roles = [(g["role"], g["primitive"]) for g in opt.param_groups]
    tag = f"exploration/sigma_{roles[0][0]}_dmp{roles[0][1] + 1}"
    assert acc.Scalars(tag)[-1].value == pytest.approx(sigma)
