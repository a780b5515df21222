"""The command lines as a new user meets them: through subprocess, with a clean environment
(MUJOCO_GL unset), bad values, stale settings, resume, umask, short runs, headless videos and
a SIGKILLed parent."""

from __future__ import annotations

import json
import os
import signal
import stat
import subprocess
import sys
import time
from pathlib import Path

import pytest

VIA = "torchdmp.tasks.reproduce_viapoint"
PNP = "torchdmp.tasks.reproduce_pick_and_place"
TINY_VIA = ["--updates", "2", "--seeds", "0", "--strategies", "goal", "--no-progress"]


def clean_env(**extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "DISPLAY")}
    env.update(extra)
    return env


def cli(module: str, *args: str, env: dict | None = None, umask: int | None = None, timeout=300):
    return subprocess.run(
        [sys.executable, "-m", module, *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        env=clean_env() if env is None else env,
        preexec_fn=None if umask is None else (lambda: os.umask(umask)),
    )


@pytest.mark.parametrize("module", [VIA, PNP])
def test_help_shows_every_option_with_its_default_and_imports_nothing_heavy(module) -> None:
    t0 = time.perf_counter()
    res = cli(module, "--help")
    elapsed = time.perf_counter() - t0
    assert res.returncode == 0 and res.stderr == ""
    text = res.stdout
    options = [w for w in text.split() if w.startswith("--") and w != "--help"]
    assert "--restart" in options and "--out" in options
    helped = text.split("options:", 1)[1]
    for flag in ("--out", "--seeds", "--updates", "--rollouts", "--decay", "--figure-every"):
        block = helped.split(flag, 1)[1].split("\n  --", 1)[0]
        assert "(default:" in block, flag
    assert elapsed < 3.0, elapsed  # about 0.15 s; generous for a loaded machine
    probe = (
        "import sys\n"
        f"from {module} import main\n"
        "try:\n    main(['--help'])\nexcept SystemExit:\n    pass\n"
        "print(sorted(m for m in ('torch', 'mujoco', 'numpy', 'matplotlib') if m in sys.modules))"
    )
    out = subprocess.run(
        [sys.executable, "-c", probe], capture_output=True, text=True, env=clean_env()
    )
    assert out.stdout.strip().splitlines()[-1] == "[]"


BAD = [
    (VIA, ["--decay", "2"], "--decay"),
    (VIA, ["--decay", "0"], "--decay"),
    (VIA, ["--eliteness", "0"], "--eliteness"),
    (VIA, ["--sigma-shape", "-1"], "--sigma-shape"),
    (VIA, ["--sigma-shape", "nan"], "--sigma-shape"),
    (VIA, ["--sigma-goal", "-0.02"], "--sigma-goal"),
    (VIA, ["--start", "nan,0,0"], "--start"),
    (VIA, ["--start", "0,0"], "--start"),
    (VIA, ["--viapoints", "a,b", "0.3,0.4"], "--viapoints"),
    (VIA, ["--seeds", "0", "0"], "--seeds"),
    (VIA, ["--seeds", "-1"], "--seeds"),
    (VIA, ["--figure-every", "-1"], "--figure-every"),
    (VIA, ["--updates", "-1"], "--updates"),
    (VIA, ["--updates", "1.5"], "--updates"),
    (VIA, ["--rollouts", "1"], "--rollouts"),
    (VIA, ["--strategies", "bogus"], "--strategies"),
    (VIA, ["--strategies", "goal", "goal"], "--strategies"),
    (VIA, ["--via-times", "0.7", "2.0"], "via_times"),
    (VIA, ["--via-times", "0.7", "inf"], "--via-times"),
    (PNP, ["--jobs", "0"], "--jobs"),
    (PNP, ["--decay", "2"], "--decay"),
    (PNP, ["--sigma-goal", "-0.02"], "--sigma-goal"),
    (PNP, ["--sigma-shape", "nan"], "--sigma-shape"),
    (PNP, ["--updates", "-1"], "--updates"),
    (PNP, ["--rollouts", "1"], "--rollouts"),
    (PNP, ["--seeds", "3", "3"], "--seeds"),
    (PNP, ["--figure-every", "-1"], "--figure-every"),
    (PNP, ["--experiments", "up-random"], "--experiments"),
]


@pytest.mark.parametrize(
    ("module", "args", "word"), BAD, ids=[f"{m.split('_')[-1]} {' '.join(a)}" for m, a, _ in BAD]
)
def test_bad_values_give_argparse_errors_and_create_nothing(tmp_path, module, args, word) -> None:
    out = tmp_path / "out"
    res = cli(module, "--out", str(out), *args)
    assert res.returncode == 2, res.stderr
    assert "Traceback" not in res.stderr
    last = res.stderr.strip().splitlines()[-1]
    assert "error:" in last and word in last, last
    assert not out.exists()


@pytest.mark.parametrize("module", [VIA, PNP])
def test_an_out_that_is_a_file_or_unwritable_is_refused(tmp_path, module) -> None:
    afile = tmp_path / "afile"
    afile.write_text("x")
    for out, word in (
        (afile, "not a folder"),
        (afile / "sub", "not a folder"),
        (Path("/proc/torchdmp-test/out"), "cannot write"),
    ):
        res = cli(module, "--out", str(out))
        assert res.returncode == 2 and "Traceback" not in res.stderr
        assert word in res.stderr.strip().splitlines()[-1]
    assert afile.read_text() == "x"


def test_stale_results_are_refused_resume_is_announced_and_restart_recomputes(tmp_path) -> None:
    out = tmp_path / "run"
    first = cli(VIA, "--out", str(out), *TINY_VIA, umask=0o002)
    assert first.returncode == 0, first.stderr
    assert "resumed" not in first.stderr
    results = (out / "results.json").read_text()
    assert stat.S_IMODE((out / "results.json").stat().st_mode) == 0o664  # the umask, not 0600
    assert stat.S_IMODE((out / "paths.png").stat().st_mode) == 0o664
    changed = ["--sigma-goal", "0.05", "--viapoints", "0.1,0.1", "0.9,0.9"]
    stale = cli(VIA, "--out", str(out), *TINY_VIA, *changed)
    assert stale.returncode == 2 and "Traceback" not in stale.stderr
    line = stale.stderr.strip()
    assert len(line.splitlines()) == 1
    assert "sigma_goal: 0.02 → 0.05" in line and "viapoints" in line
    assert "--restart" in line and "--out" in line
    assert (out / "results.json").read_text() == results  # untouched
    again = cli(VIA, "--out", str(out), *TINY_VIA, "--seeds", "0", "1")
    assert again.returncode == 0, again.stderr
    assert "resumed 1 session from checkpoints" in again.stderr
    restarted = cli(VIA, "--out", str(out), *TINY_VIA, *changed, "--restart")
    fresh = cli(VIA, "--out", str(tmp_path / "fresh"), *TINY_VIA, *changed)
    assert restarted.returncode == 0 and fresh.returncode == 0
    a = json.loads((out / "results.json").read_text())
    b = json.loads((tmp_path / "fresh" / "results.json").read_text())
    assert a["strategies"] == b["strategies"] and a["initial"] == b["initial"]
    assert a["config"]["sigma_goal"] == 0.05


def test_results_config_lists_the_strategies_and_seeds_run(tmp_path) -> None:
    out = tmp_path / "run"
    res = cli(
        VIA,
        "--out",
        str(out),
        "--updates",
        "0",
        "--seeds",
        "3",
        "1",
        "--strategies",
        "shape",
        "greedy",
        "--no-progress",
        "--no-tensorboard",
    )
    assert res.returncode == 0, res.stderr
    results = json.loads((out / "results.json").read_text())
    config = results["config"]
    assert config["strategies"] == ["shape", "greedy"] and config["seeds"] == [1, 3]
    assert "strategy" not in config and "seed" not in config
    assert results["strategies"]["shape"]["learning_curves"][0] == [results["initial"]["total"]]


def test_a_garbage_checkpoint_is_named_with_the_way_out(tmp_path) -> None:
    out = tmp_path / "run"
    assert cli(VIA, "--out", str(out), *TINY_VIA, "--no-tensorboard").returncode == 0
    ckpt = out / "sessions" / "goal_seed0" / "checkpoint.pt"
    ckpt.write_bytes(ckpt.read_bytes()[:100])
    (out / "sessions" / "goal_seed0" / ".checkpoint.pt.0123456789abcdef.tmp").write_bytes(b"x")
    res = cli(VIA, "--out", str(out), *TINY_VIA, "--no-tensorboard")
    assert res.returncode == 1 and "Traceback" not in res.stderr
    assert str(ckpt) in res.stderr and "--restart" in res.stderr
    res = cli(VIA, "--out", str(out), *TINY_VIA, "--no-tensorboard", "--restart")
    assert res.returncode == 0, res.stderr
    assert not list(out.rglob("*.tmp"))


@pytest.mark.slow
def test_pick_and_place_entry_point_runs_headless_with_one_update(tmp_path) -> None:
    """The console entry point's code path with MUJOCO_GL unset, videos included."""
    out = tmp_path / "pp"
    code = "import sys; from torchdmp.tasks.reproduce_pick_and_place import main; sys.exit(main())"
    res = subprocess.run(
        [
            sys.executable,
            "-c",
            code,
            "--out",
            str(out),
            "--experiments",
            "up-hierarchical",
            "--seeds",
            "0",
            "--updates",
            "1",
            "--jobs",
            "1",
            "--no-progress",
            "--figure-every",
            "0",
        ],
        capture_output=True,
        text=True,
        timeout=600,
        env=clean_env(),
    )
    assert res.returncode == 0, res.stderr[-3000:]
    results = json.loads((out / "results.json").read_text())
    assert results["comparison"]["converged_by_60_rollouts"]["holds"] is None
    assert results["config"]["experiments"] == ["up-hierarchical"]
    for name in ("video_up_initial.gif", "video_up_learned.gif"):
        assert (out / name).read_bytes()[:4] == b"GIF8"


def test_pick_and_place_without_updates_skips_videos_with_one_warning(tmp_path) -> None:
    out = tmp_path / "pp"
    res = cli(
        PNP,
        "--out",
        str(out),
        "--experiments",
        "up-hierarchical",
        "--seeds",
        "0",
        "--updates",
        "0",
        "--jobs",
        "1",
        "--no-progress",
        "--no-tensorboard",
        env=clean_env(MUJOCO_GL="glfw"),
    )  # a backend that cannot work here
    assert res.returncode == 0, res.stderr[-3000:]
    warnings = [ln for ln in res.stderr.splitlines() if "warning" in ln.lower()]
    assert len(warnings) == 1 and "videos skipped" in warnings[0]
    assert "Traceback" not in res.stderr
    results = json.loads((out / "results.json").read_text())
    assert all(c["holds"] is None for c in results["comparison"].values())


def _children(pid: int) -> list[int]:
    out = []
    for stat_file in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat_file.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            out.append(int(stat_file.parent.name))
    return out


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


@pytest.mark.skipif(not Path("/proc").is_dir(), reason="needs /proc")
def test_workers_die_with_a_sigkilled_parent(tmp_path) -> None:
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            PNP,
            "--out",
            str(tmp_path / "pp"),
            "--experiments",
            "up-hierarchical",
            "--seeds",
            "0",
            "1",
            "--updates",
            "3",
            "--jobs",
            "2",
            "--no-progress",
            "--no-video",
            "--no-tensorboard",
        ],
        env=clean_env(),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        workers: list[int] = []
        deadline = time.time() + 60
        while time.time() < deadline and len(workers) < 2:
            time.sleep(0.5)
            workers = [
                c
                for c in _children(proc.pid)
                if b"spawn_main" in Path(f"/proc/{c}/cmdline").read_bytes()
                and b"resource_tracker" not in Path(f"/proc/{c}/cmdline").read_bytes()
            ]
        assert len(workers) == 2, workers
        time.sleep(2.0)  # inside their sessions
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
        deadline = time.time() + 10
        while time.time() < deadline and any(_alive(w) for w in workers):
            time.sleep(0.2)
        assert not any(_alive(w) for w in workers)
    finally:
        if proc.poll() is None:
            proc.kill()


def test_pick_and_place_says_when_the_loops_run_in_numpy(tmp_path) -> None:
    res = cli(
        PNP,
        "--out",
        str(tmp_path / "pp"),
        "--experiments",
        "up-shape",
        "--seeds",
        "0",
        "--updates",
        "0",
        "--jobs",
        "1",
        "--no-progress",
        "--no-tensorboard",
        "--no-video",
        env=clean_env(TORCHDMP_JIT="0"),
    )
    assert res.returncode == 0, res.stderr[-3000:]
    notes = [ln for ln in res.stderr.splitlines() if "numba" in ln]
    assert notes == [
        "torchdmp-pick-and-place: note: numba is turned off (TORCHDMP_JIT=0): the IK and "
        "coupled roll-out loops run in numpy, about 10x slower"
    ]
    assert (tmp_path / "pp" / "results.json").exists()
