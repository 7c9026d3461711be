"""The pack's planned update (workers/update_graph.py, PackedLearner._plan): its run is device
work alone on its filled inputs (what a CUDA graph needs), the plan is kept while its key
stays and made again when a job passes the gate or an event ring fills, and on CUDA the
graph's replays compute what the kernel-by-kernel update computes."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torch.overrides import TorchFunctionMode

from workers.device_arrays import HostArrayInCapture, no_host_arrays
from workers.learner_config import LearnerConfig
from workers.pack_learner import PackedLearner

D, A, K = 12, 3, 3


def _learner(device: str = "cpu", graphs: bool = True, goals=(False, True, False),
             capacity: int = 8, holds_run: bool = False
             ) -> tuple[PackedLearner, np.random.Generator]:
    """A pack of three; `holds_run`: its replay sized for the run (observations shared,
    event stores linked), else a ring that wraps."""
    cfg = LearnerConfig(hidden=16, critic_hidden=16, batch=8, pretrain_steps=2,
                        critic_pretrain_steps=2, human_capacity=capacity,
                        replay_capacity=1000, event_capacity=200)
    low, high = -np.ones(A, np.float32), np.ones(A, np.float32)
    learner = PackedLearner(D, A, low, high, [cfg] * K, [5, 6, 7], list(goals), device=device,
                            cuda_graphs=graphs, max_transitions=1000 if holds_run else None,
                            robots=6)
    rng = np.random.default_rng(3)
    _pretrain(learner, rng)
    return learner, rng


def _pretrain(learner: PackedLearner, rng: np.random.Generator) -> float:
    """BC on 30 random expert pairs, then critic pretraining on 20 transitions; the BC loss."""
    loss = learner.pretrain(rng.normal(size=(30, D)).astype(np.float32),
                            rng.uniform(-1, 1, (30, A)))
    learner.pretrain_critic(rng.normal(size=(20, D)), rng.uniform(-1, 1, (20, A)),
                            np.zeros(20), rng.normal(size=(20, D)), np.zeros(20))
    return loss


def _pretraining_learner(device: str = "cpu", graphs: bool = True) -> PackedLearner:
    """A pack of three with 6 BC and 5 critic pretraining steps, not yet pretrained."""
    cfg = LearnerConfig(hidden=16, critic_hidden=16, batch=8, pretrain_steps=6,
                        critic_pretrain_steps=5, human_capacity=64, replay_capacity=1000,
                        event_capacity=200)
    low, high = -np.ones(A, np.float32), np.ones(A, np.float32)
    return PackedLearner(D, A, low, high, [cfg] * K, [5, 6, 7], [False, True, False],
                         device=device, cuda_graphs=graphs, robots=6)


def _assert_networks_close(a: PackedLearner, b: PackedLearner, atol: float) -> None:
    for name in ("actor", "online", "target"):
        assert torch.allclose(getattr(a, name).flat, getattr(b, name).flat, rtol=0,
                              atol=atol), name


def _feed(learner: PackedLearner, rng: np.random.Generator, counts: list[int],
          events: bool = True) -> None:
    """Human labels counts[j] for job j, and 6 transitions a job (some violating and
    successful when `events`)."""
    jobs = [j for j, c in enumerate(counts) if c]
    n = sum(counts)
    learner.add_human_data(jobs, [counts[j] for j in jobs],
                           rng.normal(size=(n, D)).astype(np.float32),
                           rng.uniform(-1, 1, (n, A)).astype(np.float32))
    m = 6 * K
    flags = (rng.random(m) < 0.3) if events else np.zeros(m, dtype=bool)
    learner.add_transitions(np.arange(K), np.full(K, 6), rng.normal(size=(m, D)),
                            rng.uniform(-1, 1, (m, A)), flags, rng.normal(size=(m, D)),
                            np.zeros(m), flags[::-1].copy(), robots=np.tile(np.arange(6), K))


class _NoHostReads(TorchFunctionMode):
    """Fails on any call that reads a tensor back to the host or indexes with a bool mask
    (a hidden nonzero: both wait for the device, which a CUDA graph cannot)."""

    READS = {"item", "tolist", "numpy", "cpu", "__bool__", "__int__", "__float__",
             "__index__", "nonzero", "masked_select"}

    def __torch_function__(self, func, types, args=(), kwargs=None):
        name = getattr(func, "__name__", "")
        if name in self.READS:
            raise AssertionError(f"the planned update reads a tensor on the host: {name}")
        if name in {"__getitem__", "__setitem__"}:
            index = args[1] if len(args) > 1 else None
            for part in index if isinstance(index, tuple) else (index,):
                if isinstance(part, torch.Tensor) and part.dtype == torch.bool:
                    raise AssertionError("the planned update indexes with a bool mask")
        return func(*args, **(kwargs or {}))


@pytest.mark.parametrize("holds_run", [False, True])
def test_the_planned_update_runs_on_the_device_alone(holds_run):
    """The run of an update's plan (two iterations, policy and critics, goal critic jobs
    among them; the replay a wrapping ring or one that holds the run, with linked event
    stores) copies no host array and reads nothing back: the conditions of a CUDA graph's
    capture, checked on the CPU."""
    learner, rng = _learner(holds_run=holds_run)
    _feed(learner, rng, [12, 12, 12])
    jobs = np.arange(K)
    inputs, run = learner._plan([("policy", jobs), ("critics", jobs)] * 2, learner.human, 8)
    values = torch.as_tensor(inputs.fill())
    before = learner.actor.flat.detach().clone()
    with no_host_arrays(), _NoHostReads():
        loss = run(values)
    assert loss is not None and torch.isfinite(loss)
    assert not torch.equal(before, learner.actor.flat.detach())  # it trained
    with no_host_arrays(), pytest.raises(HostArrayInCapture, match="must not read host arrays"):
        learner._plan([("policy", jobs)], learner.human, 8)  # planning does copy


def test_the_pretraining_plans_run_on_the_device_alone():
    """The runs of the pretraining's plans (BC on its bootstrap of the expert pairs, then the
    critics on the pretraining transitions) copy no host array and read nothing back, so
    that on CUDA they can be captured."""
    from workers.pack_stores import PackedBootstrap

    learner, rng = _learner()
    cfg, jobs = learner.config, np.arange(K)
    dataset = PackedBootstrap(K, cfg.members, D, A, cfg.bootstrap, learner.streams,
                              learner.device, 30)
    dataset.add(list(jobs), torch.as_tensor(rng.normal(size=(K * 30, D)), dtype=torch.float32),
                torch.as_tensor(rng.uniform(-1, 1, (K * 30, A)), dtype=torch.float32),
                [30] * K)
    for steps, data in (([("policy", jobs)], dataset), ([("critics", jobs)], learner.human)):
        inputs, run = learner._plan(steps, data, 8)
        values = torch.as_tensor(inputs.fill())
        with no_host_arrays(), _NoHostReads():
            run(values)


def test_update_keeps_its_plan_while_its_key_stays(monkeypatch):
    """A plan is made when the jobs that train change (a job passes the gate), when an event
    ring first holds rows, and when the human store grows; otherwise each update reuses it."""
    learner, rng = _learner()
    made = []
    plan = learner._plan
    monkeypatch.setattr(learner, "_plan", lambda *a: made.append(1) or plan(*a))
    runs_before = learner._updates.eager_runs  # the pretraining's steps
    _feed(learner, rng, [9, 0, 9], events=False)  # jobs 0 and 2 past the gate (> 8)
    assert list(learner.update()) == [True, False, True] and len(made) == 1
    for _ in range(3):
        _feed(learner, rng, [1, 0, 1], events=False)
        learner.update()
    assert len(made) == 1
    _feed(learner, rng, [1, 9, 1], events=False)  # job 1 passes the gate
    assert learner.update().all() and len(made) == 2
    _feed(learner, rng, [1, 1, 1], events=True)  # event rings get their first rows
    learner.update()
    assert len(made) == 3
    _feed(learner, rng, [1, 1, 1], events=True)
    learner.update()
    assert len(made) == 3
    _feed(learner, rng, [60, 60, 60], events=True)  # the store grows past its 8 rows
    learner.update()
    assert len(made) == 4
    assert learner._updates.eager_runs - runs_before == 8
    assert learner._updates.graph_runs == 0


def test_a_plan_run_equals_the_steps_one_by_one():
    """The update's plan (both iterations in one hash and one fill) gives the same bits as
    the same steps called one at a time (`policy_step`, `critics_step`)."""
    a, rng_a = _learner()
    b, rng_b = _learner()
    for learner, rng in ((a, rng_a), (b, rng_b)):
        _feed(learner, rng, [12, 12, 12])
    a.update()
    jobs = np.arange(K)
    for _ in range(a.config.iters_per_step):
        b.policy_step(jobs)
        b.critics_step(jobs)
    for name in ("actor", "online", "target"):
        assert torch.equal(getattr(a, name).flat, getattr(b, name).flat)
    assert a.streams.state() == b.streams.state()
    assert np.array_equal(a.actor_adam.steps, b.actor_adam.steps)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_graph_replays_agree_with_the_kernel_by_kernel_update_on_cuda():
    """On CUDA the update replayed as a CUDA graph and the same update launched kernel by
    kernel agree on every network after 8 updates across a gate change and the first event
    rows (float32: to 1e-6; a graph replays the kernels it captured, so in practice the
    same bits); graphs were captured and replayed: at least one while job 1 waits at the
    gate and one after (the store is large enough not to grow)."""
    runs = []
    for graphs in (True, False):
        learner, rng = _learner("cuda", graphs, goals=(False, True, True), capacity=4096,
                                holds_run=True)
        for step in range(8):
            _feed(learner, rng, [12, 0 if step < 2 else 12, 12], events=step >= 4)
            learner.update()
        torch.cuda.synchronize()
        runs.append(learner)
    graphed, eager = runs
    _assert_networks_close(graphed, eager, 1e-6)
    assert graphed._updates.captures >= 2 and graphed._updates.graph_runs >= 2
    assert eager._updates.graph_runs == 0


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_pretraining_replayed_as_graphs_agrees_with_kernel_by_kernel_on_cuda():
    """On CUDA a pack's pretraining (BC, then the critics) replayed as graphs and launched
    kernel by kernel agree on every network (to 1e-6); each phase was captured once."""
    runs = []
    for graphs in (True, False):
        learner = _pretraining_learner("cuda", graphs)
        _pretrain(learner, np.random.default_rng(3))
        torch.cuda.synchronize()
        runs.append(learner)
    graphed, eager = runs
    _assert_networks_close(graphed, eager, 1e-6)
    # each phase: its first run warms up (eager), the second is captured, then replays
    assert graphed._updates.captures == 2
    assert graphed._updates.graph_runs == (6 - 1) + (5 - 1)
    assert eager._updates.graph_runs == 0


def _expert(seed: int = 0):
    """A small expert module of the test's sizes (random weights), as the pack's label."""
    from tasks.experts.policy import Expert

    torch.manual_seed(seed)
    return Expert(D, A, [16], np.zeros(D), np.ones(D), 5.0, -np.ones(A), np.ones(A)).eval()


def test_the_planned_forward_runs_on_the_device_alone():
    """The run of `act_and_signals`' plan (policy, signals, goal risk and the expert's labels)
    copies no host array and reads nothing back: a CUDA graph can hold it."""
    learner, rng = _learner()
    expert = _expert()
    obs = rng.normal(size=(K * 6, D)).astype(np.float32)
    inputs, run = learner._plan_forward(obs.shape[0], expert)
    learner._forward_obs = obs
    values = torch.as_tensor(inputs.fill())
    with torch.inference_mode(), no_host_arrays(), _NoHostReads():
        out = run(values)
    assert out.shape == (K * 6 * (2 * A + 2) + 6,)  # one job (job 1) has a goal critic
    assert torch.isfinite(out).all()


def test_forward_with_labels_gives_the_same_numbers_and_the_experts_actions():
    """`act_and_signals(obs, label=expert)` gives the same actions and signals, bit for bit,
    as without a label, and the expert's own actions at every robot; its plan is kept from
    call to call while the networks train, and made again when a checkpoint's normaliser
    replaces the tensors it reads."""
    learner, rng = _learner()
    expert = _expert()
    obs = rng.normal(size=(K * 6, D)).astype(np.float32)
    plain = learner.act_and_signals(obs)
    labelled = learner.act_and_signals(obs, label=expert)
    assert plain.labels is None and labelled.labels.dtype == np.float32
    for got, want in zip(labelled[:3], plain[:3], strict=True):
        assert np.array_equal(got, want)
    assert labelled.goal_risk.keys() == {1}
    assert np.array_equal(labelled.goal_risk[1], plain.goal_risk[1])
    assert np.array_equal(labelled.labels, expert(obs))
    runs = learner._forwards.eager_runs
    _feed(learner, rng, [12, 12, 12])
    learner.update()  # the parameters change in place: the same plan, new numbers
    again = learner.act_and_signals(obs, label=expert)
    assert not np.array_equal(again.actions, labelled.actions)
    assert learner._forwards._runs == 2 and learner._forwards.eager_runs == runs + 1
    state = learner.state_dict()
    learner.load_state_dict(state)  # new normaliser tensors: a new plan
    assert np.array_equal(learner.act_and_signals(obs, label=expert).actions, again.actions)
    assert learner._forwards._runs == 1


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_the_forward_graph_agrees_with_the_kernel_by_kernel_forward_on_cuda():
    """On CUDA the step's forward replayed as a CUDA graph and the same forward launched
    kernel by kernel agree (float32: to 1e-6) on actions, signals, goal risk and labels at
    every step of 6, with updates in between (the graph reads the trained parameters) and
    the normaliser fitted after the capture; graphs were captured and replayed."""
    outputs = []
    for graphs in (True, False):
        learner, rng = _learner("cuda", graphs, goals=(False, True, True), capacity=4096,
                                holds_run=True)
        learner.normalizer_fitted[:] = False
        expert = _expert().to("cuda")
        obs_rng = np.random.default_rng(11)
        steps = []
        for step in range(6):
            obs = obs_rng.normal(size=(K * 6, D)).astype(np.float32)
            if step == 3:
                learner.fit_normalizer(obs, range(K))
            steps.append(learner.act_and_signals(obs, label=expert))
            _feed(learner, rng, [12, 12, 12], events=step >= 2)
            learner.update()
        outputs.append(steps)
        if graphs:
            assert learner._forwards.captures == 1 and learner._forwards.graph_runs == 5
    for graphed, eager in zip(*outputs, strict=True):
        for name in ("actions", "uncertainty", "risk", "labels"):
            np.testing.assert_allclose(getattr(graphed, name), getattr(eager, name),
                                       rtol=0, atol=1e-6, err_msg=name)
        assert graphed.goal_risk.keys() == eager.goal_risk.keys() == {1, 2}
        for j in (1, 2):
            np.testing.assert_allclose(graphed.goal_risk[j], eager.goal_risk[j], rtol=0,
                                       atol=1e-6)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_a_plan_that_cannot_be_captured_runs_eager_with_a_warning():
    """A plan whose run reads a device value on the host (not capturable) warns once, keeps
    why, turns its graphs off and still gives every run's result; a plan that copies a host
    array inside the capture is a bug and raises."""
    from workers.device_arrays import HostInputs
    from workers.update_graph import GraphCaptureWarning, PlannedRuns

    runs = PlannedRuns(torch.device("cuda"))
    state = {"x": np.arange(4.0)}

    def plan():
        inputs = HostInputs()
        at = inputs.add(4, lambda: state["x"])
        return inputs, lambda values: torch.tensor(values[at].sum().item() * 2.0,
                                                   device="cuda")

    out = [float(runs.run("k", plan))]
    with pytest.warns(GraphCaptureWarning, match="kernel by kernel"):
        state["x"] = state["x"] + 1
        out.append(float(runs.run("k", plan)))
    state["x"] = state["x"] + 1
    out.append(float(runs.run("k", plan)))
    assert out == [12.0, 20.0, 28.0]
    assert runs.graphs is False and runs.capture_failure and runs.graph_runs == 0
    bad = PlannedRuns(torch.device("cuda"))

    def copies_inside():
        from workers.device_arrays import to_device

        inputs = HostInputs()
        inputs.add(1, lambda: np.ones(1))
        return inputs, lambda values: to_device(np.ones(2), torch.device("cuda")) + values[0]

    bad.run("k", copies_inside)  # the warm-up is eager: copying is allowed there
    with pytest.raises(HostArrayInCapture):
        bad.run("k", copies_inside)


def test_pretraining_keeps_one_plan_per_phase_and_gives_the_bits_of_fresh_plans(monkeypatch):
    """BC and then critic pretraining run through kept plans (one each, so that on CUDA
    their thousands of steps replay as graphs), with the same bits as a plan made afresh
    for every step."""
    def pretrained(fresh: bool) -> PackedLearner:
        learner = _pretraining_learner()
        made = []
        plan = learner._plan
        monkeypatch.setattr(learner, "_plan", lambda *a: made.append(1) or plan(*a))
        if fresh:  # what policy_step and critics_step did before plans were kept
            def run_fresh(steps, dataset, batch):
                inputs, run = learner._plan(steps, dataset, batch)
                return run(torch.as_tensor(inputs.fill()))
            monkeypatch.setattr(learner, "_run_steps", run_fresh)
        learner.loss = _pretrain(learner, np.random.default_rng(3))
        assert len(made) == (6 + 5 if fresh else 2), len(made)  # a plan per step, or per phase
        return learner

    kept, fresh = pretrained(False), pretrained(True)
    for name in ("actor", "online", "target"):
        assert torch.equal(getattr(kept, name).flat, getattr(fresh, name).flat), name
    assert kept.loss == fresh.loss and kept.streams.state() == fresh.streams.state()
    assert np.array_equal(kept.critic_adam.steps, fresh.critic_adam.steps)
