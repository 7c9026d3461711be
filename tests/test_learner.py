"""The learner (rules.md#learner): batched ensemble, signals, critics, determinism."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from oracles import copy_member
from pydantic import ValidationError
from torch import nn

from workers.critics import CriticHead, TwinQCritics
from workers.ensemble import BatchedMLP
from workers.learner import Learner, LearnerConfig, resolve_precision
from workers.learner_config import precision_name

# Exact checks run in float32 on every machine; bfloat16 has its own tests below.
SMALL = {"hidden": 32, "critic_hidden": 32, "batch": 64, "precision": "float32"}
PRECISIONS = ["float32", "bfloat16"]


@pytest.fixture(autouse=True, scope="module")
def one_thread():
    """Tiny networks run faster on one thread, and the shared CI cores stay free."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def small_learner(obs_dim: int = 4, act_dim: int = 2, seed: int = 0, goal: bool = False,
                  low=None, high=None, **overrides) -> Learner:
    low = -np.ones(act_dim) if low is None else low
    high = np.ones(act_dim) if high is None else high
    return Learner(obs_dim, act_dim, low, high, LearnerConfig(**{**SMALL, **overrides}),
                   seed=seed, goal_critic=goal)


def linear_stacks(mlp: BatchedMLP) -> list[nn.Sequential]:
    """torch.nn.Linear stacks holding the same weights as each member of `mlp`."""
    stacks = []
    for e in range(mlp.members):
        layers: list[nn.Module] = []
        for i, (w, b) in enumerate(zip(mlp.weights, mlp.biases, strict=True)):
            lin = nn.Linear(w.shape[1], w.shape[2])
            with torch.no_grad():
                lin.weight.copy_(w[e].T)
                lin.bias.copy_(b[e, 0])
            layers.append(lin)
            if i < mlp.n_layers - 1:
                layers.append(nn.ReLU())
        stacks.append(nn.Sequential(*layers))
    return stacks


def all_state_tensors(learner: Learner) -> list[torch.Tensor]:
    out: list[torch.Tensor] = []

    def walk(x):
        if isinstance(x, torch.Tensor):
            out.append(x)
        elif isinstance(x, dict):
            for k in sorted(x, key=str):
                walk(x[k])
        elif isinstance(x, list | tuple):
            for v in x:
                walk(v)

    walk(learner.state_dict())
    return out


# ------------------------------------------------------------------ batched ensemble
@pytest.mark.parametrize("shared_input", [False, True])
def test_batched_mlp_equals_separate_linear_stacks_forward_and_gradients(shared_input):
    gen = torch.Generator().manual_seed(3)
    mlp = BatchedMLP(5, [7, 16, 16, 3], gen)
    stacks = linear_stacks(mlp)
    x = torch.randn(11, 7) if shared_input else torch.randn(5, 11, 7)
    target = torch.randn(5, 11, 3)
    out = mlp(x)
    assert out.shape == (5, 11, 3)
    (out - target).square().sum().backward()
    for e, net in enumerate(stacks):
        xe = x if shared_input else x[e]
        ref = net(xe)
        torch.testing.assert_close(out[e], ref, rtol=1e-5, atol=1e-6)
        (ref - target[e]).square().sum().backward()
        linears = [m for m in net if isinstance(m, nn.Linear)]
        for w, b, lin in zip(mlp.weights, mlp.biases, linears, strict=True):
            torch.testing.assert_close(w.grad[e], lin.weight.grad.T, rtol=1e-5, atol=1e-6)
            torch.testing.assert_close(b.grad[e, 0], lin.bias.grad, rtol=1e-5, atol=1e-6)


def test_one_adam_over_stacked_weights_equals_one_adam_per_member():
    gen = torch.Generator().manual_seed(4)
    mlp = BatchedMLP(5, [6, 12, 12, 2], gen)
    stacks = linear_stacks(mlp)
    opt = torch.optim.Adam(mlp.parameters(), lr=1e-2, fused=True)
    opts = [torch.optim.Adam(net.parameters(), lr=1e-2) for net in stacks]
    x, y = torch.randn(5, 9, 6), torch.randn(5, 9, 2)
    for _ in range(3):
        opt.zero_grad()
        (mlp(x) - y).square().mean(dim=(1, 2)).sum().backward()
        opt.step()
        for e, (net, o) in enumerate(zip(stacks, opts, strict=True)):
            o.zero_grad()
            (net(x[e]) - y[e]).square().mean().backward()
            o.step()
    for e, net in enumerate(stacks):
        torch.testing.assert_close(mlp(x)[e], net(x[e]), rtol=1e-4, atol=1e-5)


def test_init_matches_linear_default_range():
    mlp = BatchedMLP(5, [100, 64, 1], torch.Generator().manual_seed(0))
    bound = 1 / np.sqrt(100)
    w = mlp.weights[0].detach()
    assert float(w.abs().max()) <= bound and float(w.abs().max()) > 0.95 * bound
    assert not torch.equal(w[0], w[1])  # members start different


# ----------------------------------------------------------------------------- signals
def test_uncertainty_is_exactly_zero_when_members_agree():
    learner = small_learner(seed=1)
    for e in range(1, learner.config.members):
        copy_member(learner.actor, 0, e)
    obs = np.random.default_rng(0).normal(size=(50, 4)).astype(np.float32)
    actions, uncertainty = learner.act(obs)
    assert np.all(uncertainty == 0.0)
    with torch.no_grad():
        member0 = torch.tanh(learner.actor(learner._norm_obs(torch.from_numpy(obs))))[0]
    np.testing.assert_array_equal(actions, member0.numpy())  # bounds are [-1, 1]


def test_uncertainty_normalised_by_max_var_closed_form():
    # Saturate the members: 2 output `high`, 3 output `low` in every dim. Population variance
    # per dim = 0.4 * 0.6 * (high - low)^2 = 0.96 * half^2, so u = 0.96 for any bounds.
    low, high = np.array([-2.0, 0.0, 5.0]), np.array([1.0, 0.5, 9.0])
    learner = small_learner(act_dim=3, low=low, high=high)
    with torch.no_grad():
        learner.actor.weights[-1].zero_()
        learner.actor.biases[-1][:2] = 30.0
        learner.actor.biases[-1][2:] = -30.0
    actions, u = learner.act(np.zeros((4, 4), np.float32))
    np.testing.assert_allclose(u, 0.96, rtol=1e-6)
    np.testing.assert_allclose(actions, np.tile(0.4 * high + 0.6 * low, (4, 1)), rtol=1e-6)


def test_uncertainty_equals_numpy_variance_over_max_var():
    low, high = np.array([-1.0, -3.0]), np.array([1.0, 1.0])
    learner = small_learner(low=low, high=high, seed=5)
    obs = np.random.default_rng(1).normal(size=(30, 4)).astype(np.float32) * 3
    actions, u = learner.act(obs)
    with torch.no_grad():
        z = torch.tanh(learner.actor(learner._norm_obs(torch.from_numpy(obs)))).double().numpy()
    members = (high + low) / 2 + (high - low) / 2 * z  # (E, N, A) in action units
    max_var = np.mean(((high - low) / 2) ** 2)
    np.testing.assert_allclose(u, members.var(axis=0).mean(axis=1) / max_var, rtol=1e-5)
    np.testing.assert_allclose(actions, members.mean(axis=0), rtol=1e-5, atol=1e-6)
    assert u.shape == (30,) and np.all(u > 0) and np.all(u <= 1)


def test_act_stays_in_bounds_even_saturated():
    low, high = np.array([-0.3, 2.0]), np.array([0.7, 2.1])
    learner = small_learner(low=low, high=high)
    obs = np.random.default_rng(2).normal(size=(200, 4)).astype(np.float32) * 1e4
    with torch.no_grad():
        learner.actor.weights[-1].mul_(1e3)  # push tanh into saturation
    actions, u = learner.act(obs)
    assert actions.dtype == np.float32 and actions.shape == (200, 2)
    assert np.all(actions >= low.astype(np.float32)) and np.all(actions <= high.astype(np.float32))
    assert np.all((u >= 0) & (u <= 1))


# ------------------------------------------------------------------------- training
def linear_expert_data(n: int, seed: int, obs_dim: int = 4, act_dim: int = 2):
    rng = np.random.default_rng(seed)
    w = np.random.default_rng(100).normal(size=(obs_dim, act_dim))
    obs = rng.normal(size=(n, obs_dim)) * np.array([1.0, 10.0, 0.1, 3.0])[:obs_dim]
    act = np.clip(obs / np.array([1.0, 10.0, 0.1, 3.0])[:obs_dim] @ w * 0.4, -1, 1)
    return obs.astype(np.float32), act.astype(np.float32)


@pytest.mark.parametrize("precision", PRECISIONS)
def test_bc_pretraining_reduces_mse_on_linear_expert(precision):
    obs, act = linear_expert_data(2000, seed=0)
    test_obs, test_act = linear_expert_data(500, seed=1)
    learner = small_learner(seed=0, hidden=64, precision=precision)
    before = np.mean((learner.act(test_obs)[0] - test_act) ** 2)
    learner.pretrain(obs, act, steps=300)
    after = np.mean((learner.act(test_obs)[0] - test_act) ** 2)
    assert after < before / 20, (before, after)
    assert after < 5e-3
    assert learner.human_data_size == 2000  # the demos seed the human dataset


def test_normaliser_fitted_once_on_the_demos():
    obs, act = linear_expert_data(1000, seed=0)
    learner = small_learner()
    learner.pretrain(obs, act, steps=0)
    np.testing.assert_allclose(learner._obs_mean.numpy(), obs.mean(0), rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(1 / learner._obs_inv_std.numpy(), obs.std(0), rtol=1e-5)
    learner.pretrain(obs * 5 + 3, act, steps=0)  # frozen after the first fit
    np.testing.assert_allclose(learner._obs_mean.numpy(), obs.mean(0), rtol=1e-5, atol=1e-5)


def toy_constraint_transitions(n: int, seed: int):
    """2-D states in [-1, 1]^2, action = a push along x; violation when next x > 0.5."""
    rng = np.random.default_rng(seed)
    obs = rng.uniform(-1, 1, size=(n, 2)).astype(np.float32)
    act = rng.uniform(-1, 1, size=(n, 1)).astype(np.float32)
    next_obs = obs.copy()
    next_obs[:, 0] += 0.1 * act[:, 0]
    violation = next_obs[:, 0] > 0.5
    return obs, act, violation, next_obs, violation.copy()


@pytest.mark.parametrize("precision", PRECISIONS)
def test_safety_critic_learns_a_toy_constraint(precision):
    learner = small_learner(obs_dim=2, act_dim=1, seed=0, hidden=16, critic_hidden=64,
                            batch=128, critic_lr=1e-3, polyak=0.01, precision=precision)
    learner.pretrain_critic(*toy_constraint_transitions(4000, seed=0), steps=400)
    grid = np.linspace(-1, 1, 41, dtype=np.float32)
    xs, ys = np.meshgrid(grid, grid)
    states = np.stack([xs.ravel(), ys.ravel()], axis=1)
    risk = learner.risk(states, np.zeros((len(states), 1), np.float32))
    assert risk.shape == (len(states),)
    violating_side, safe_side = states[:, 0] > 0.7, states[:, 0] < 0.1
    assert risk[violating_side].min() > 0.8, risk[violating_side].min()
    assert risk[safe_side].max() < 0.2, risk[safe_side].max()
    assert risk[violating_side].mean() > 0.95 and risk[safe_side].mean() < 0.05


def test_goal_critic_learns_success_and_goal_risk_is_one_minus_q():
    rng = np.random.default_rng(0)
    obs = rng.uniform(-1, 1, size=(2000, 2)).astype(np.float32)
    act = rng.uniform(-1, 1, size=(2000, 1)).astype(np.float32)
    success = obs[:, 0] > 0.5
    learner = small_learner(obs_dim=2, act_dim=1, goal=True, critic_hidden=64, batch=128,
                            critic_lr=1e-3)
    # One-step episodes: Q_goal(s, a) = success(s).
    learner.pretrain_critic(obs, act, np.zeros(2000), obs, np.ones(2000), success, steps=300)
    states = np.array([[0.9, 0.0], [0.8, -0.5], [-0.5, 0.3], [0.0, 0.9]], np.float32)
    g = learner.goal_risk(states, np.zeros((4, 1), np.float32))
    assert np.all(g[:2] < 0.1) and np.all(g[2:] > 0.9), g
    with torch.no_grad():
        x = learner._critic_input(states, np.zeros((4, 1), np.float32))
        q = torch.sigmoid(learner.critics.online(x).squeeze(-1))[2:].amin(0).double().numpy()
    np.testing.assert_allclose(g, 1 - q, rtol=1e-6)


def test_critic_bank_step_equals_separate_critics():
    """Safety + goal critics trained in one batched bank == each trained alone."""
    heads = [CriticHead("safety", 0.5, "max"), CriticHead("goal", 0.9, "min")]
    cpu = torch.device("cpu")
    bank = TwinQCritics(heads, 5, 16, 1e-2, 0.1, torch.Generator().manual_seed(0), cpu)
    alone = [TwinQCritics([h], 5, 16, 1e-2, 0.1, torch.Generator().manual_seed(1), cpu)
             for h in heads]
    for k, critic in enumerate(alone):
        for mine, theirs in ((critic.online, bank.online), (critic.target, bank.target)):
            with torch.no_grad():
                for p, q in zip(mine.parameters(), theirs.parameters(), strict=True):
                    p.copy_(q[2 * k:2 * k + 2])
    gen = torch.Generator().manual_seed(2)
    for _ in range(3):
        x, next_x = torch.randn(2, 32, 5, generator=gen), torch.randn(2, 32, 5, generator=gen)
        signal = torch.bernoulli(torch.full((2, 32), 0.3), generator=gen)
        mask = torch.bernoulli(torch.full((2, 32), 0.8), generator=gen)
        bank.step(x, signal, next_x, mask)
        for k, critic in enumerate(alone):
            critic.step(x[k:k + 1], signal[k:k + 1], next_x[k:k + 1], mask[k:k + 1])
    probe = torch.randn(50, 5, generator=gen)
    for k, (head, critic) in enumerate(zip(heads, alone, strict=True)):
        torch.testing.assert_close(bank.value(probe, head.name),
                                   critic.value(probe, head.name), rtol=1e-5, atol=1e-6)
        torch.testing.assert_close(bank.target.weights[1][2 * k:2 * k + 2],
                                   critic.target.weights[1], rtol=1e-5, atol=1e-6)
    twins = bank.twins(probe, "goal")
    torch.testing.assert_close(bank.value(probe, "goal"), twins.amin(0))
    torch.testing.assert_close(bank.value(probe, "safety"), bank.twins(probe, "safety").amax(0))


def test_critic_target_is_signal_plus_discounted_merged_target():
    heads = [CriticHead("safety", 0.5, "max"), CriticHead("goal", 0.9, "min")]
    bank = TwinQCritics(heads, 3, 8, 1e-3, 1.0, torch.Generator().manual_seed(0),
                        torch.device("cpu"))
    x, next_x = torch.randn(2, 4, 3), torch.randn(2, 4, 3)
    signal = torch.tensor([[1.0, 0, 0, 1], [0, 1, 0, 0]])
    mask = torch.tensor([[0.0, 1, 1, 1], [1, 0, 1, 1]])
    with torch.no_grad():
        q_next = torch.sigmoid(bank.target(
            next_x.repeat_interleave(2, dim=0)).squeeze(-1))  # (4, B)
        q_now = torch.sigmoid(bank.online(x.repeat_interleave(2, dim=0)).squeeze(-1))
    y = torch.stack([signal[0] + mask[0] * 0.5 * q_next[:2].amax(0),
                     signal[1] + mask[1] * 0.9 * q_next[2:].amin(0)])
    expected = (q_now.view(2, 2, 4) - y[:, None]).square().mean(dim=2).sum()
    torch.testing.assert_close(bank.step(x, signal, next_x, mask), expected)
    # polyak = 1: the target now equals the online networks.
    torch.testing.assert_close(bank.target.weights[1], bank.online.weights[1].detach())


def test_update_does_nothing_at_or_below_batch_size():
    obs, act = linear_expert_data(64, seed=0)  # exactly batch = 64
    learner = small_learner()
    learner.add_human_data(obs, act)
    before = [t.clone() for t in all_state_tensors(learner)]
    weights = learner.actor.weights[1].detach().clone()
    assert learner.update() is False
    after = all_state_tensors(learner)
    assert all(torch.equal(a, b) for a, b in zip(before, after, strict=True))
    learner.add_human_data(obs[:1], act[:1])
    assert learner.update() is True
    assert learner.updates_done == learner.config.iters_per_step
    assert not torch.equal(learner.actor.weights[1], weights)


def test_update_trains_critics_only_with_enough_transitions():
    obs, act = linear_expert_data(200, seed=0)
    learner = small_learner()
    learner.add_human_data(obs, act)
    safety_before = learner.critics.online.weights[1].detach().clone()
    learner.add_transitions(obs[:10], act[:10], np.zeros(10), obs[:10], np.zeros(10))
    assert learner.update()
    assert torch.equal(learner.critics.online.weights[1], safety_before)
    learner.add_transitions(obs, act, np.zeros(200), obs, np.zeros(200))
    assert learner.update()
    assert not torch.equal(learner.critics.online.weights[1], safety_before)


def run_script(seed: int, bootstrap: str = "poisson") -> Learner:
    obs, act = linear_expert_data(300, seed=0)
    t = toy_constraint_transitions(300, seed=1)
    learner = small_learner(obs_dim=2, act_dim=1, seed=seed, goal=True, bootstrap=bootstrap)
    learner.pretrain(t[0], t[1], steps=5)
    learner.pretrain_critic(*t, success=t[2], steps=3)
    for _ in range(3):
        learner.add_human_data(t[0][:7], t[1][:7])
        learner.add_transitions(*t[:4], t[4], t[2])
        learner.update()
    return learner


@pytest.mark.parametrize("bootstrap", ["poisson", "bernoulli", "none"])
def test_same_seed_is_bit_identical_and_other_seed_differs(bootstrap):
    a, b, c = run_script(7, bootstrap), run_script(7, bootstrap), run_script(8, bootstrap)
    ta, tb = all_state_tensors(a), all_state_tensors(b)
    assert len(ta) == len(tb)
    assert all(torch.equal(x, y) for x, y in zip(ta, tb, strict=True))
    assert not torch.equal(a.actor.weights[0], c.actor.weights[0])
    obs = np.random.default_rng(3).normal(size=(9, 2)).astype(np.float32)
    np.testing.assert_array_equal(a.act(obs)[0], b.act(obs)[0])
    np.testing.assert_array_equal(a.risk(obs, a.act(obs)[0]), b.risk(obs, b.act(obs)[0]))


def test_checkpoint_resumes_bit_identically(tmp_path):
    obs, act = linear_expert_data(300, seed=0)
    a = small_learner(seed=3, goal=True)
    a.pretrain(obs, act, steps=3)
    a.add_transitions(obs, act, obs[:, 0] > 1, obs, obs[:, 0] > 1, obs[:, 1] > 10)
    a.update()
    a.save(tmp_path / "learner.pt")
    a.update()
    a.update()
    b = small_learner(seed=99, goal=True)  # seed is overwritten by the checkpoint
    b.load(tmp_path / "learner.pt")
    b.update()
    b.update()
    assert all(torch.equal(x, y) for x, y in
               zip(all_state_tensors(a), all_state_tensors(b), strict=True))
    with pytest.raises(ValueError, match="config"):
        small_learner(goal=True, lr=1e-3).load(tmp_path / "learner.pt")


# ---------------------------------------------------------------------- bad inputs
def test_bad_inputs_raise_clear_errors():
    learner = small_learner()
    with pytest.raises(ValueError, match=r"obs must have shape \(k, 4\)"):
        learner.act(np.zeros((3, 5), np.float32))
    with pytest.raises(ValueError, match="act has 2 rows"):
        learner.add_human_data(np.zeros((3, 4)), np.zeros((2, 2)))
    with pytest.raises(ValueError, match="obs contains NaN"):
        learner.act(np.full((1, 4), np.nan))
    with pytest.raises(ValueError, match="violation must hold only 0/1"):
        learner.add_transitions(np.zeros((2, 4)), np.zeros((2, 2)), [0, 2], np.zeros((2, 4)),
                                [0, 0])
    with pytest.raises(ValueError, match="high > low"):
        Learner(4, 2, [0, 0], [1, 0])
    with pytest.raises(RuntimeError, match="goal_critic=True"):
        learner.goal_risk(np.zeros((1, 4)), np.zeros((1, 2)))
    with pytest.raises(ValidationError, match="bootstrap"):
        LearnerConfig(bootstrap="jackknife")
    with pytest.raises(ValidationError, match="batch"):
        LearnerConfig(batch=0)
    with pytest.raises(ValidationError, match="extra"):
        LearnerConfig(hiden=3)


def test_config_defaults_and_per_task_critic_pretraining():
    c = LearnerConfig()
    assert (c.members, c.hidden, c.lr, c.batch, c.iters_per_step, c.pretrain_steps) == \
        (5, 256, 3e-4, 512, 2, 1000)
    assert (c.gamma_risk, c.gamma_goal, c.polyak, c.violating_fraction) == \
        (0.5, 0.999, 2e-4, 0.25)
    assert c.critic_pretrain_polyak is None
    # float32 on every CPU by default: the same digits on machines with and without AMX.
    assert c.precision == "float32" and LearnerConfig.for_task("ball_balance").precision == "float32"
    assert Learner(3, 2, -np.ones(2), np.ones(2), LearnerConfig(hidden=4, critic_hidden=4)
                   ).precision == "float32"
    bb = LearnerConfig.for_task("ball_balance")
    assert (bb.critic_pretrain_steps, bb.critic_pretrain_polyak) == (500, 0.02)
    assert LearnerConfig.for_task("allegro_hand").critic_pretrain_steps == 5000
    assert LearnerConfig.for_task("allegro_hand").critic_pretrain_polyak is None
    assert LearnerConfig.for_task("humanoid").critic_pretrain_steps == 500
    assert LearnerConfig.for_task("ball_balance", critic_pretrain_steps=7).critic_pretrain_steps == 7
    assert LearnerConfig.for_task("ball_balance",
                                  critic_pretrain_polyak=None).critic_pretrain_polyak is None
    with pytest.raises(ValidationError, match="critic_pretrain_polyak"):
        LearnerConfig(critic_pretrain_polyak=0.0)


def test_fast_pretraining_target_makes_safe_states_read_safe():
    """With the Polyak rate 2e-4 of rules.md#safety-critic the target hardly moves in a few
    hundred pretraining steps, so a safe state's target stays near gamma x the untrained 0.5
    (what ball_balance showed); `critic_pretrain_polyak` lets the target follow during
    pretraining only."""
    data = toy_constraint_transitions(4000, seed=0)
    grid = np.linspace(-1, 1, 41, dtype=np.float32)
    xs, ys = np.meshgrid(grid, grid)
    states = np.stack([xs.ravel(), ys.ravel()], axis=1)
    safe = states[:, 0] < 0.1
    risk = {}
    for fast in (None, 0.02):
        learner = small_learner(obs_dim=2, act_dim=1, seed=0, hidden=16, critic_hidden=64,
                                batch=128, critic_lr=1e-3, polyak=2e-4,
                                critic_pretrain_polyak=fast)
        learner.pretrain_critic(*data, steps=300)
        # The fleet's updates use the rate of rules.md#safety-critic again.
        assert learner.critics.polyak == 2e-4
        risk[fast] = learner.risk(states, np.zeros((len(states), 1), np.float32))
    assert np.median(risk[None][safe]) > 0.2
    assert np.median(risk[0.02][safe]) < 0.05
    assert risk[0.02][states[:, 0] > 0.7].mean() > 0.9  # the unsafe side still reads unsafe
    # Exactly the same as running the steps with the critics' rate set by hand.
    a = small_learner(obs_dim=2, act_dim=1, seed=3, critic_pretrain_polyak=0.05)
    b = small_learner(obs_dim=2, act_dim=1, seed=3)
    a.pretrain_critic(*data, steps=20)
    b.critics.polyak = 0.05
    b.pretrain_critic(*data, steps=20)
    for x, y in zip(a.critics.target.parameters(), b.critics.target.parameters(), strict=True):
        assert torch.equal(x, y)


def test_bfloat16_precision_tracks_float32():
    obs, act = linear_expert_data(500, seed=0)
    fp32, bf16 = small_learner(seed=2), small_learner(seed=2, precision="bfloat16")
    assert (fp32.precision, bf16.precision) == ("float32", "bfloat16")
    test_obs = linear_expert_data(100, seed=1)[0]
    a32, u32 = fp32.act(test_obs)
    a16, u16 = bf16.act(test_obs)  # same init weights, bf16 hidden matmuls
    np.testing.assert_allclose(a16, a32, atol=0.03)
    bf16.pretrain(obs, act, steps=150)
    fp32.pretrain(obs, act, steps=150)
    test_act = linear_expert_data(100, seed=1)[1]
    assert np.mean((bf16.act(test_obs)[0] - test_act) ** 2) < 2 * np.mean(
        (fp32.act(test_obs)[0] - test_act) ** 2) + 1e-3


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_cuda_matches_cpu_init_and_trains_deterministically(tmp_path):
    obs, act = linear_expert_data(500, seed=0)
    cpu = small_learner(seed=4, goal=True)
    gpu = Learner(4, 2, -np.ones(2), np.ones(2), LearnerConfig(**SMALL), device="cuda", seed=4,
                  goal_critic=True)
    # Initial weights come from the CPU generator: same on every device.
    torch.testing.assert_close(gpu.actor.weights[1].cpu(), cpu.actor.weights[1])
    np.testing.assert_allclose(gpu.act(obs)[0], cpu.act(obs)[0], atol=1e-5)

    def train(learner: Learner) -> Learner:
        learner.pretrain(obs, act, steps=20)
        learner.pretrain_critic(obs, act, obs[:, 0] > 1, obs, obs[:, 0] > 1, obs[:, 1] > 5,
                                steps=10)
        for _ in range(3):
            learner.add_human_data(obs[:5], act[:5])
            learner.add_transitions(obs[:50], act[:50], obs[:50, 0] > 1, obs[:50],
                                    obs[:50, 0] > 1, obs[:50, 1] > 5)
            learner.update()
        return learner

    a = train(gpu)
    b = train(Learner(4, 2, -np.ones(2), np.ones(2), LearnerConfig(**SMALL), device="cuda",
                      seed=4, goal_critic=True))
    actions, u = a.act(obs)
    assert np.all(np.abs(actions) <= 1) and np.all((u >= 0) & (u <= 1))
    assert a.risk(obs, actions).shape == (500,) and a.goal_risk(obs, actions).shape == (500,)
    np.testing.assert_array_equal(actions, b.act(obs)[0])
    a.save(tmp_path / "gpu.pt")
    c = Learner(4, 2, -np.ones(2), np.ones(2), LearnerConfig(**SMALL), device="cuda", seed=0,
                goal_critic=True)
    c.load(tmp_path / "gpu.pt")
    a.update()
    c.update()
    assert all(torch.equal(x, y) for x, y in
               zip(all_state_tensors(a), all_state_tensors(c), strict=True))


def test_auto_precision_is_the_devices_default_and_tf32_needs_cuda():
    # auto: float32 on every CPU (AMX or not: bfloat16 is asked for by name), tf32 on CUDA.
    cpu, cuda = torch.device("cpu"), torch.device("cuda")
    assert (precision_name("auto", cpu), precision_name("auto", cuda)) == ("float32", "tf32")
    assert resolve_precision("auto", cpu) == resolve_precision("tf32", cuda) == torch.float32
    assert resolve_precision("bfloat16", cuda) == torch.bfloat16
    with pytest.raises(ValueError, match="tf32.*needs a CUDA device"):
        precision_name("tf32", cpu)
    with pytest.raises(ValueError, match="tf32.*needs a CUDA device"):
        small_learner(precision="tf32")
    learner = small_learner(precision="auto")
    assert learner.config_dict()["precision_resolved"] == learner.precision == "float32"
    assert learner.config_dict()["precision"] == "auto"
