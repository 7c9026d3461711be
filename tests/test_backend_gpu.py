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


@pytest.mark.parametrize("device", ["cpu", "cuda"])
@pytest.mark.parametrize("reset_worlds", [0, 4])
def test_a_reset_writes_only_its_worlds_rows_on_the_device(reset_worlds, device):
    """The device's qpos, qvel and ctrl after a reset: the drawn rows (in float32) in the
    reset worlds, every other world's bits as before (the rows go to the device alone, by
    the scatter kernel), on both forward paths; on Warp's CPU device and on CUDA."""
    if device == "cuda":
        import torch

        if not torch.cuda.is_available():
            pytest.skip("needs a CUDA device")
    env = _warp_env("humanoid", 10, reset_worlds=reset_worlds, device=device)
    env.reset(None)
    rng = np.random.default_rng(4)
    for _ in range(3):
        env.step(rng.uniform(env.action_low, env.action_high, size=(10, env.act_dim)))
    d = env.backend._d
    before = {name: getattr(d, name).numpy().copy() for name in ("qpos", "qvel", "ctrl")}
    ids = np.array([7, 1, 4])
    drawn = env.task.sample_reset(rng, ids.size)
    env.backend.reset(ids, drawn)
    keep = np.setdiff1d(np.arange(10), ids)
    for name in ("qpos", "qvel", "ctrl"):
        now = getattr(d, name).numpy()
        np.testing.assert_array_equal(now[keep], before[name][keep])
        np.testing.assert_array_equal(now[ids], getattr(drawn, name).astype(np.float32))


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


def _warp_env(task: str, n: int, reset_worlds: int | None = None,
              device: str = "cpu") -> TaskEnv:
    from tasks.base import task_class

    env = TaskEnv(task_class(task)(), n, seed=5, backend="gpu", device=device)
    if reset_worlds is not None:
        env.backend.reset_worlds = reset_worlds
    return env


def _same_physics(a: TaskEnv, b: TaskEnv, rows=slice(None)) -> bool:
    return all(np.array_equal(x[rows], y[rows])
               for x, y in zip(a.backend.physics(), b.backend.physics(), strict=True))


@pytest.mark.parametrize("task", ["ball_balance", "humanoid"])
def test_a_few_worlds_reset_on_the_spare_data_get_the_same_state_and_sensors(task):
    """Resets of up to `reset_worlds` worlds run their forward on a spare Data: the reset
    worlds' state, sensors and observations are those of a forward on all N worlds, bit
    for bit (Warp's CPU device), and their next steps too."""
    n = 12
    spare, whole = _warp_env(task, n), _warp_env(task, n, reset_worlds=0)
    assert spare.backend.reset_worlds == min(backend_gpu.RESET_WORLDS, n - 1) == n - 1
    rng = np.random.default_rng(0)
    spare.reset(None), whole.reset(None)  # all 12: the forward on all worlds, both
    assert spare.backend._spare is None
    reset = np.zeros(n, dtype=bool)
    reset[[1, 5, 7]] = True
    for t in range(4):
        actions = rng.uniform(spare.action_low, spare.action_high, size=(n, spare.act_dim))
        spare.step(actions), whole.step(actions)
        if t == 1:
            a, b = spare.reset(reset), whole.reset(reset)
            assert spare.backend._spare is not None
            np.testing.assert_array_equal(a[reset], b[reset])
        assert _same_physics(spare, whole, reset), t


def test_a_reset_on_the_spare_data_leaves_the_other_worlds_steps_as_without_it():
    """MuJoCo C resets one world alone; so does the spare Data: the other worlds step on
    exactly as if no world had reset (a forward on all N worlds recomputes their derived
    quantities at their current state, and on ball_balance their next steps move)."""
    n = 12
    reset_one, reset_none = _warp_env("ball_balance", n), _warp_env("ball_balance", n)
    reset_one.reset(None), reset_none.reset(None)
    rng = np.random.default_rng(1)
    others = np.arange(n) != 4
    for t in range(6):
        actions = rng.uniform(reset_one.action_low, reset_one.action_high, size=(n, 3))
        reset_one.step(actions), reset_none.step(actions)
        if t == 1:
            reset_one.reset(~others)
        assert _same_physics(reset_one, reset_none, others), t
    assert not _same_physics(reset_one, reset_none, ~others)


def test_more_resets_than_the_spare_holds_take_the_forward_on_all_worlds():
    n = 8
    env, whole = _warp_env("ball_balance", n, reset_worlds=2), _warp_env("ball_balance", n, 0)
    env.reset(None), whole.reset(None)
    three = np.zeros(n, dtype=bool)
    three[:3] = True
    env.reset(three), whole.reset(three)
    assert env.backend._spare is None and _same_physics(env, whole)


def test_work_run_captured_runs_once_then_is_captured_then_replayed():
    """`_run_captured` on a CUDA device (a stand-in Warp here): the first call launches
    the kernels (loading their modules), the second captures them into a graph and replays
    it, later calls only replay; with `cuda_graphs` off, or where a capture fails, it
    launches them at every call."""
    from contextlib import contextmanager
    from types import SimpleNamespace

    backend = backend_gpu.GpuBackend(BallBalance().model, 2, device="cpu")
    events: list[str] = []
    capturing = [False]

    @contextmanager
    def scoped_capture():
        capturing[0] = True
        yield SimpleNamespace(graph="graph")
        capturing[0] = False

    backend._wp = SimpleNamespace(
        get_device=lambda device: SimpleNamespace(is_cuda=True),
        ScopedCapture=scoped_capture,
        capture_launch=lambda graph: events.append(f"replay {graph}"))

    def launch():
        events.append("captured" if capturing[0] else "launched")

    for _ in range(3):
        backend._run_captured("masked reset", launch)
    assert events == ["launched", "captured", "replay graph", "replay graph"]
    # with the graphs off (for kernel timing) the kernels launch at every call
    backend.cuda_graphs = False
    events.clear()
    for _ in range(2):
        backend._run_captured("masked reset", launch)
    assert events == ["launched", "launched"]
    backend.cuda_graphs = True

    def no_capture():
        raise RuntimeError("no capture here")

    backend._wp.ScopedCapture = no_capture
    events.clear()
    with pytest.warns(backend_gpu.GraphCaptureWarning):
        for _ in range(3):
            backend._run_captured("spare forward", launch)
    assert events == ["launched"] * 3


def test_resets_on_cuda_replay_their_graphs_and_agree_with_the_forward_on_all_worlds():
    """On CUDA: the masked reset and the spare Data's forward are captured on their second
    use and replayed after, and the reset worlds' observations agree with a forward on all
    worlds (to float32 and solver tolerance: CUDA's contact order may differ run to run)."""
    import torch

    if not torch.cuda.is_available():
        pytest.skip("needs a CUDA device")
    from tasks.base import task_class

    n = 256
    spare, whole = (TaskEnv(task_class("humanoid")(), n, seed=5, backend="gpu",
                            device="cuda") for _ in range(2))
    whole.backend.reset_worlds = 0
    spare.reset(None), whole.reset(None)
    rng = np.random.default_rng(0)
    for _ in range(4):
        actions = rng.uniform(spare.action_low, spare.action_high, size=(n, spare.act_dim))
        spare.step(actions), whole.step(actions)
        mask = np.zeros(n, dtype=bool)
        mask[rng.choice(n, 5, replace=False)] = True
        a, b = spare.reset(mask), whole.reset(mask)
        np.testing.assert_allclose(a[mask], b[mask], atol=1e-4, rtol=1e-4)
    graphs = spare.backend._graphs
    assert graphs["masked reset"] not in (None, False)
    assert graphs["spare forward"] not in (None, False)


def test_a_changed_spare_size_makes_a_new_spare_data():
    n = 10
    env, whole = _warp_env("ball_balance", n), _warp_env("ball_balance", n, reset_worlds=0)
    env.reset(None), whole.reset(None)
    for size, count in ((2, 2), (5, 4)):
        env.backend.reset_worlds = size
        mask = np.zeros(n, dtype=bool)
        mask[:count] = True
        env.reset(mask), whole.reset(mask)
        assert env.backend._spare["worlds"] == size and _same_physics(env, whole, mask)
