"""The signal recorder: what the allocators saw, exactly, and nothing changed by watching."""

from __future__ import annotations

import numpy as np
import pytest

from workers.allocation import StepSignals
from workers.signal_log import SignalRecorder, format_summary


class _Counting:
    def __init__(self) -> None:
        self.calls = []

    def allocate(self, signals, assignment, connect) -> None:
        self.calls.append((signals.t, assignment, connect))


def _signals(t, u, r, violating, g=None):
    n = len(u)
    return StepSignals(t=t, uncertainty=np.asarray(u, float), risk=np.asarray(r, float),
                       goal_risk=None if g is None else np.asarray(g, float),
                       violating=np.asarray(violating, bool), states=np.zeros((n, 2)),
                       actions=np.zeros((n, 1)), p_now=np.ones(n))


def test_quantiles_and_threshold_shares_over_non_violating_robot_steps():
    rng = np.random.default_rng(0)
    steps, n = 50, 8
    inner = _Counting()
    rec = SignalRecorder(inner, steps, n)
    u, r = rng.random((steps, n)), rng.random((steps, n))
    violating = rng.random((steps, n)) < 0.2
    for t in range(steps):
        rec.allocate(_signals(t, u[t], r[t], violating[t]), "A", "C")
    assert [c[0] for c in inner.calls] == list(range(steps))
    assert all(c[1:] == ("A", "C") for c in inner.calls)  # delegated as given
    out = rec.summary({"u_thresh": 0.3, "r_thresh": 0.9, "t_W": 5})
    ok = ~violating
    expected_u = u[ok].astype(np.float32).astype(np.float64)
    assert out["signals"]["uncertainty"]["count"] == ok.sum()
    assert out["signals"]["uncertainty"]["q90"] == pytest.approx(np.quantile(expected_u, 0.9))
    assert out["signals"]["risk"]["max"] == pytest.approx(r[ok].max(), rel=1e-6)
    assert "goal_risk" not in out["signals"]
    assert out["thresholds"]["u_thresh"]["share_above"] == pytest.approx(
        (u[ok].astype(np.float32) >= 0.3).mean())
    assert out["thresholds"]["r_thresh"]["share_above"] == pytest.approx(
        (r[ok].astype(np.float32) >= 0.9).mean())
    assert set(out["thresholds"]) == {"u_thresh", "r_thresh"}
    text = format_summary(out)
    assert "uncertainty" in text and "u_thresh = 0.3" in text


def test_goal_risk_is_recorded_when_given_and_short_jobs_are_cut():
    rec = SignalRecorder(_Counting(), steps=10, n_robots=3)
    rec.allocate(_signals(0, [0.1, 0.2, 0.3], [0, 0, 0], [False, True, False],
                          g=[0.5, 0.6, 0.7]), None, None)
    out = rec.summary()
    assert out["signals"]["goal_risk"]["count"] == 2
    assert out["signals"]["goal_risk"]["max"] == pytest.approx(0.7)
    assert out["thresholds"] == {}


def test_shares_at_extra_values_and_unknown_signal():
    rec = SignalRecorder(_Counting(), steps=2, n_robots=4)
    rec.allocate(_signals(0, [0, 0, 0, 0], [0.1, 0.2, 0.3, 0.9], [False] * 4), None, None)
    rec.allocate(_signals(1, [0, 0, 0, 0], [0.5, 0.6, 0.2, 0.1], [False, False, True, True]),
                 None, None)
    out = rec.summary({"r_thresh": 0.5}, at={"risk": [0.2, 0.5]})
    # Six non-violating robot-steps: risks 0.1 0.2 0.3 0.9 0.5 0.6 (float32 0.2 >= 0.2).
    assert out["at"]["risk"] == {"0.2": pytest.approx(5 / 6), "0.5": pytest.approx(3 / 6)}
    assert out["thresholds"]["r_thresh"]["share_above"] == pytest.approx(3 / 6)
    assert "risk >= 0.2: 83.33% of robot-steps" in format_summary(out)
    with pytest.raises(ValueError, match="unknown signal 'rsik'"):
        rec.summary(at={"rsik": [0.1]})


def test_threshold_shares_count_non_violating_robot_steps_exactly():
    from workers.signal_log import ThresholdShares

    # Job 0 has both thresholds, job 1 only u_thresh (another value), job 2 none (random).
    shares = ThresholdShares([{"u_thresh": 0.3, "r_thresh": 0.5, "t_W": 5},
                              {"u_thresh": 0.2}, {"budget": 10}], [False] * 3)
    u0 = np.array([[0.1, 0.3, 0.9, 0.5], [0.1, 0.3, 0.9, 0.5], [1.0, 1.0, 1.0, 1.0]])
    r0 = np.array([[0.5, 0.4, 0.6, 1.0], [0.5, 0.4, 0.6, 1.0], [1.0, 1.0, 1.0, 1.0]])
    v0 = np.array([[False, False, False, True]] * 3)
    shares.count(np.arange(3), v0, {"uncertainty": u0, "risk": r0})
    # Step 1: job 1 is not counted (it failed, or is not among the jobs given).
    shares.count(np.array([0, 2]), np.zeros((2, 4), dtype=bool),
                 {"uncertainty": np.array([[0.29, 0.31, 0.0, 0.0], [0.0] * 4]),
                  "risk": np.array([[0.49, 0.5, 0.0, 0.0], [0.0] * 4])})
    # Job 0: 7 non-violating robot-steps; u >= 0.3: 0.3, 0.9, 0.31; r >= 0.5: 0.5, 0.6, 0.5.
    assert shares.summary(0) == {
        "u_thresh": {"value": 0.3, "signal": "uncertainty", "rule": ">=", "share": 3 / 7,
                     "robot_steps": 7},
        "r_thresh": {"value": 0.5, "signal": "risk", "rule": ">=", "share": 3 / 7,
                     "robot_steps": 7}}
    # Job 1: 3 robot-steps, u >= 0.2: 0.3 and 0.9.
    assert shares.summary(1) == {
        "u_thresh": {"value": 0.2, "signal": "uncertainty", "rule": ">=", "share": 2 / 3,
                     "robot_steps": 3}}
    assert shares.summary(2) == {}  # random: none
    assert ThresholdShares([{"budget": 10}], [False]).summary(0) == {}


def test_threshold_shares_of_ft_use_its_combined_z():
    from workers.allocation import make_policy
    from workers.assignment import HumanAssignment
    from workers.signal_log import ThresholdShares

    n = 6
    policy = make_policy("ft", {"alpha": 0.5, "thresh": 0.0}, n, 1, np.ones(n),
                         np.random.default_rng(0), 10)
    shares = ThresholdShares([{"alpha": 0.5, "thresh": 0.0}], [True])
    # A job whose policy has no combined z does not count a `thresh` it may have.
    assert ThresholdShares([{"thresh": 0.0}], [False]).summary(0) == {}
    a = HumanAssignment(1, n, 5, 5)
    u = np.array([0.1, 0.2, 0.3, 0.4, 0.5, 0.6])
    violating = np.array([False] * 5 + [True])
    a.begin_step(None)
    signals = _signals(0, u, np.zeros(n), list(violating), g=u)
    shares.count(np.array([0]), violating[None], {"uncertainty": u[None],
                                                  "risk": np.zeros((1, n))})
    policy.allocate(signals, a, lambda j: True)
    shares.count_z(0, policy.combined_z(signals), violating)
    a.end_step()
    # One step: z = z(g) = z(u) is above 0 for the three largest; robot 5 is violating.
    assert shares.summary(0)["thresh"] == {"value": 0.0, "signal": "combined_z", "rule": ">",
                                           "share": 2 / 5, "robot_steps": 5}
