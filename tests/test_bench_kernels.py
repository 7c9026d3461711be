"""`fleetpipe bench physics --kernels`: each MuJoCo Warp kernel's device time, tallied by
phase and kind, ranked; refused before any work where there is no CUDA device."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
from typer.testing import CliRunner

from pipeline.bench import physics
from pipeline.cli import app

TIMING = {"TIMING_KERNEL": 1, "TIMING_KERNEL_BUILTIN": 2, "TIMING_MEMCPY": 4,
          "TIMING_MEMSET": 8, "TIMING_GRAPH": 16, "TIMING_ALL": 0xFFFFFFFF}


def test_kernel_names_lose_warp_decoration_only():
    assert physics.kernel_name("forward kernel solve_init_3f2a9c01") == "solve_init"
    assert physics.kernel_name("builtin kernel copy") == "copy"
    assert physics.kernel_name("Memcpy HtoD") == "Memcpy HtoD"
    # a name that merely ends in a word of 8 letters keeps it
    assert physics.kernel_name("forward kernel _qderiv_actuator") == "_qderiv_actuator"
    assert physics.kernel_name("forward kernel a_deadbeef_0badf00d") == "a_deadbeef"


def test_kernel_table_sums_per_step_by_phase_and_kind_and_ranks():
    tally = {("step", "kernel", "solve"): [8, 6.0], ("step", "memcpy", "DtoH"): [4, 1.0],
             ("reset", "kernel", "reset_nworld"): [2, 3.0]}
    table = physics.kernel_table(tally, steps=4, top=2)
    assert table["device_ms_per_step"] == pytest.approx(2.5)
    assert table["by_phase"] == {"step": {"ms": 1.75, "launches": 3.0},
                                 "reset": {"ms": 0.75, "launches": 0.5}}
    assert table["by_kind_ms_per_step"] == {"kernel": 2.25, "memcpy": 0.25}
    assert [row["name"] for row in table["top"]] == ["solve", "reset_nworld"]
    assert table["top"][0] == {"name": "solve", "phase": "step", "kind": "kernel",
                               "ms_per_step": 1.5, "launches_per_step": 2.0, "share": 0.6}


class FakeWarp(SimpleNamespace):
    """Warp's timing calls: each phase records the activities `script` gives it."""

    def __init__(self, script: list[list[tuple[int, str, float]]]) -> None:
        super().__init__(**TIMING)
        self.script, self.open = list(script), False

    def timing_begin(self, cuda_filter):
        assert not self.open and cuda_filter == TIMING["TIMING_ALL"]
        self.open = True

    def timing_end(self):
        self.open = False
        return [SimpleNamespace(filter=f, name=name, elapsed=ms)
                for f, name, ms in self.script.pop(0)]


class EndingEnv:
    """A fake env of 3 worlds whose world 0 ends its episode at every second step."""

    n, act_dim = 3, 1
    action_low, action_high = -np.ones(1), np.ones(1)

    def __init__(self) -> None:
        self.t = 0

    def step(self, actions):
        self.t += 1
        done = np.array([self.t % 2 == 0, False, False])
        return SimpleNamespace(done=done, violation=np.zeros(3, bool))

    def reset(self, mask):
        assert mask.tolist() == [True, False, False]


def test_the_kernel_timer_tallies_each_phase_of_the_timed_steps_only():
    step = [(1, "forward kernel solve_0123abcd", 2.0), (4, "Memcpy DtoH", 0.5)]
    reset = [(1, "forward kernel reset_nworld_89abcdef", 1.0)]
    # warm-up step 1, then timed steps 2 (ends: a reset), 3, 4 (a reset)
    wp = FakeWarp([step, step, reset, step, step, reset])
    timer = physics._KernelTimer(wp)
    run = physics.random_steps(EndingEnv(), steps=3, warmup=1, seed=0, parts=timer)
    assert run["resets"] == 2 and not wp.script
    assert timer.tally == {("step", "kernel", "solve"): [3, 6.0],
                           ("step", "memcpy", "Memcpy DtoH"): [3, 1.5],
                           ("reset", "kernel", "reset_nworld"): [2, 2.0]}


def test_kernel_times_need_cuda_and_are_refused_before_any_step(monkeypatch):
    pytest.importorskip("mujoco_warp")
    import warp as wp

    monkeypatch.setattr(wp, "is_cuda_available", lambda: False)  # Warp's CPU device
    steps = []
    monkeypatch.setattr(physics, "random_steps", lambda *a, **k: steps.append(1))
    with pytest.raises(ValueError, match="CUDA device"):
        physics.bench("ball_balance", robots=2, steps=3, backend="gpu", kernels=2)
    assert not steps


def test_the_command_refuses_kernels_without_mujoco_warp_on_cuda():
    runner = CliRunner()
    result = runner.invoke(app, ["bench", "physics", "--kernels", "3"])
    assert result.exit_code == 2 and "--backend gpu" in result.output
    assert "Traceback" not in result.output
    pytest.importorskip("mujoco_warp")
    import warp as wp

    if wp.is_cuda_available():
        pytest.skip("this machine has a CUDA device")
    result = runner.invoke(app, ["bench", "physics", "--backend", "gpu", "--kernels", "3"])
    assert result.exit_code == 2 and "no CUDA device" in result.output


def test_on_cuda_the_kernels_are_timed_one_by_one_and_steps_agree_with_the_graphs():
    """On CUDA: steps with the graphs off agree with the replayed ones (the same kernels;
    CUDA's contact order may differ, hence a tolerance), and the profile tallies the
    substeps' kernels with a positive device time."""
    import torch

    if not torch.cuda.is_available():
        pytest.skip("needs a CUDA device")
    from tasks.base import task_class
    from tasks.env import TaskEnv

    n = 64
    graphed, launched = (TaskEnv(task_class("humanoid")(), n, seed=2, backend="gpu",
                                 device="cuda") for _ in range(2))
    launched.backend.cuda_graphs = False
    graphed.reset(None), launched.reset(None)
    rng = np.random.default_rng(1)
    for _ in range(3):
        actions = rng.uniform(graphed.action_low, graphed.action_high, size=(n, 21))
        a, b = graphed.step(actions), launched.step(actions)
        np.testing.assert_allclose(a.obs, b.obs, atol=1e-4, rtol=1e-4)
    assert not any(isinstance(k, int) for k in launched.backend._graphs)
    result = physics.bench("humanoid", robots=n, steps=3, backend="gpu", warmup=2,
                           kernels=3)
    table = result["kernels"]
    assert table["by_phase"]["step"]["ms"] > 0 and table["by_phase"]["step"]["launches"] > 10
    assert table["by_kind_ms_per_step"]["kernel"] > 0
    assert any(row["kind"] == "kernel" for row in table["top"])


def test_the_kernel_report_puts_the_device_sum_beside_the_replayed_step():
    tally = {("step", "kernel", "solve"): [8, 6.0], ("reset", "kernel", "reset_nworld"): [2, 2.0]}
    text = physics.kernel_report(physics.kernel_table(tally, steps=2),
                                 {"backend": 5.0, "pull": 0.5, "reset": 0.5, "task": 1.0})
    first, header, *rows = text.splitlines()
    assert "4.00 ms (step 3.00 ms in 4 launches, reset 1.00 ms in 1 launches)" in first
    assert "against 6.00 ms" in first and "phase" in header
    assert rows[0].split() == ["3.000", "4.0", "75.0%", "step", "kernel", "solve"]
    assert len(rows) == 2
