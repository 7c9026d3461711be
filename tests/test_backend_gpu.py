"""The MuJoCo Warp backend, run on Warp's CPU device: same task functions, same states,
outcomes within float32/solver tolerance of MuJoCo C (the reference)."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("mujoco_warp")

from tasks import backend_gpu  # noqa: E402
from tasks.ball_balance import BallBalance  # noqa: E402
from tasks.base import ResetState  # noqa: E402
from tasks.env import TaskEnv  # noqa: E402

N = 8


@pytest.fixture()
def envs():
    """A CPU and a Warp env of N worlds with the same seed (so the same reset draws)."""
    task = BallBalance()
    cpu = TaskEnv(task, N, seed=3, backend="cpu", nthread=1)
    gpu = TaskEnv(task, N, seed=3, backend="gpu", device="cpu")
    return cpu, gpu


def _state(env) -> ResetState:
    p = env.backend.physics()
    return ResetState(p.qpos.copy(), p.qvel.copy(), p.ctrl.copy())


def test_same_state_same_observation(envs):
    cpu, gpu = envs
    cpu.reset(None), gpu.reset(None)  # the same seed draws the same initial states
    np.testing.assert_allclose(gpu.backend.physics().qpos, cpu.backend.physics().qpos,
                               atol=1e-6)
    from tasks.experts import load_expert

    expert = load_expert("ball_balance")
    obs = cpu.observe()
    for _ in range(100):  # catch the ball, then copy the CPU state over
        obs = cpu.step(expert(obs)).obs
    state = _state(cpu)
    cpu.backend.reset(np.arange(N), state)
    gpu.backend.reset(np.arange(N), state)
    a, b = cpu.observe(), gpu.observe()
    np.testing.assert_allclose(b[:, :12], a[:, :12], atol=1e-5)  # joints and ball
    # Force/torque / 20 come from the constraint solver (4 iterations from a cold start in
    # both engines): close at a settled state, not equal.
    np.testing.assert_allclose(b[:, 12:], a[:, 12:], atol=0.05)


def test_masked_reset_leaves_other_worlds_alone(envs):
    _, gpu = envs
    gpu.reset(None)
    for _ in range(5):
        gpu.step(np.zeros((N, 3)))
    before = [x.copy() for x in gpu.backend.physics()]
    mask = np.zeros(N, dtype=bool)
    mask[2] = True
    gpu.reset(mask)
    after = gpu.backend.physics()
    for x, y in zip(before, after, strict=True):
        np.testing.assert_array_equal(np.delete(y, 2, axis=0), np.delete(x, 2, axis=0))
    assert not np.array_equal(after.qpos[2], before[0][2])
    assert gpu.elapsed[2] == 0 and gpu.elapsed[0] == 5


@pytest.mark.slow
def test_episode_outcomes_match_the_cpu_backend(envs):
    from tasks.experts import load_expert

    cpu, gpu = envs
    expert = load_expert("ball_balance")
    oa, ob = cpu.reset(None), gpu.reset(None)
    for _ in range(cpu.episode_length):
        sa, sb = cpu.step(expert(oa)), gpu.step(expert(ob))
        oa, ob = sa.obs, sb.obs
    # Contacts make single trajectories diverge; the episodes' outcomes agree.
    assert abs(gpu.episode_return.mean() - cpu.episode_return.mean()) < 0.03 * 500
    assert abs(int(gpu.violation.sum()) - int(cpu.violation.sum())) <= 1


def test_missing_warp_is_a_clear_error(monkeypatch):
    monkeypatch.setattr(backend_gpu, "warp_available", lambda: False)
    with pytest.raises(ImportError, match=r"pip install -e '\.\[gpu\]'"):
        backend_gpu.GpuBackend(BallBalance().model, 2)


def test_a_failed_graph_capture_warns_says_why_and_still_steps(monkeypatch):
    backend = backend_gpu.GpuBackend(BallBalance().model, 2, device="cpu")

    def no_capture():
        raise RuntimeError("capture not supported here")

    monkeypatch.setattr(backend._wp, "ScopedCapture", no_capture)
    with pytest.warns(backend_gpu.GraphCaptureWarning, match="no CUDA graph of 4 substeps"):
        assert backend._graph(4) is None
    assert backend.capture_failures == {"4 substeps": "RuntimeError: capture not supported here"}
    before = backend.physics().qpos.copy()
    backend._substeps(4)  # what step() runs without a graph
    backend._pull()
    assert not np.array_equal(backend.physics().qpos, before)


def test_execution_options_are_checked_set_and_drop_the_captured_graphs():
    backend = backend_gpu.GpuBackend(BallBalance().model, 2, device="cpu")
    backend._graphs["forward"] = object()  # a graph captured with the old options
    for bad, match in (({"iterations": 3}, "'iterations' is not a MuJoCo Warp execution "
                        "option; valid: graph_conditional, broadphase"),
                       ({"broadphase": "BVH"}, "broadphase 'BVH' is not one of NXN, "
                        "SAP_TILE, SAP_SEGMENTED")):
        with pytest.raises(ValueError, match=match):
            backend.set_execution_options(graph_conditional=False, **bad)
        assert backend._m.opt.graph_conditional and "forward" in backend._graphs
    backend.set_execution_options(graph_conditional=False, broadphase="SAP_TILE")
    assert backend._m.opt.graph_conditional is False
    assert backend._m.opt.broadphase == backend._mjw.BroadphaseType.SAP_TILE
    assert backend._graphs == {}
