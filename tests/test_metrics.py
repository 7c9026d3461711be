"""Per-step metrics: cumulative columns, RoHE by hand, schema, final metrics, atomic writes."""

from __future__ import annotations

import json
import os

import numpy as np
import pandas as pd
import pytest

from tasks import atomic
from tasks.atomic import write_json_atomic, write_parquet_atomic
from workers import metrics
from workers.metrics import (
    COLUMNS,
    DTYPES,
    MetricsRecorder,
    final_metrics,
)

# Four hand-made steps: (successes, violations, hard_resets, idle, human_effort, attempts,
# failed_attempts, reward, switches).
STEPS = [
    (0, 1, 0, 2, 3, 4, 1, 1.5, 2),
    (2, 0, 1, 1, 0, 0, 0, -0.5, 0),
    (1, 2, 0, 0, 5, 3, 3, 2.0, 1),
    (0, 0, 2, 4, 1, 1, 0, 0.25, 0),
]


def recorded(total_steps: int = 4, **kwargs) -> MetricsRecorder:
    rec = MetricsRecorder(total_steps, **kwargs)
    for t, row in enumerate(STEPS[:total_steps]):
        s, v, hr, idle, eff, att, fail, rew, sw = row
        rec.record(t, successes=s, violations=v, hard_resets=hr, idle=idle, human_effort=eff,
                   attempts=att, failed_attempts=fail, reward=rew, switches=sw)
    return rec


def test_rohe_matches_hand_computation():
    frame = recorded().to_frame()
    # cum successes 0, 2, 3, 3; cum effort 3, 3, 8, 9.
    assert frame["cum_successes"].tolist() == [0, 2, 3, 3]
    assert frame["cum_human_effort"].tolist() == [3, 3, 8, 9]
    np.testing.assert_allclose(frame["rohe"], [0.0, 200 / 4, 300 / 9, 300 / 10], rtol=0, atol=1e-12)
    # Unscaled Eq. 3: cum reward 1.5, 1.0, 3.0, 3.25.
    np.testing.assert_allclose(frame["rohe_reward"], [1.5 / 4, 1.0 / 4, 3.0 / 9, 3.25 / 10],
                               rtol=0, atol=1e-12)


def test_rohe_reward_uses_human_over_robot_factor():
    frame = recorded(n_humans=5, n_robots=100).to_frame()
    np.testing.assert_allclose(frame["rohe_reward"],
                               0.05 * np.array([1.5 / 4, 1.0 / 4, 3.0 / 9, 3.25 / 10]),
                               rtol=0, atol=1e-15)
    # RoHE (success based) does not depend on the factor.
    np.testing.assert_array_equal(frame["rohe"], recorded().to_frame()["rohe"])


def test_columns_order_dtypes_and_cumsums():
    frame = recorded().to_frame()
    assert tuple(frame.columns) == COLUMNS
    assert COLUMNS[:10] == ("step", "successes", "violations", "hard_resets", "idle",
                            "human_effort", "attempts", "failed_attempts", "reward", "switches")
    assert {c: str(frame[c].dtype) for c in frame.columns} == DTYPES
    # The instability counters are appended: every earlier column keeps its place.
    assert COLUMNS[-4:] == ("rohe", "rohe_reward", "instabilities", "cum_instabilities")
    assert frame["step"].tolist() == [0, 1, 2, 3]
    raw = np.array(STEPS, dtype=np.float64)
    for k, name in enumerate(metrics.COUNTERS):
        np.testing.assert_array_equal(frame[name].to_numpy(dtype=np.float64), raw[:, k])
        np.testing.assert_array_equal(frame[f"cum_{name}"].to_numpy(dtype=np.float64),
                                      np.cumsum(raw[:, k]))


def test_final_metrics_reads_last_row():
    final = final_metrics(recorded(n_humans=5, n_robots=100).to_frame())
    assert final == {
        "rohe": pytest.approx(30.0, abs=1e-12),
        "cumulative_success": 3,
        "cumulative_human_effort": 9,
        "cumulative_violations": 3,
        "cumulative_hard_resets": 3,
        "cumulative_idle": 7,
        "cumulative_reward": pytest.approx(3.25, abs=1e-12),
        "rohe_reward": pytest.approx(0.05 * 0.325, abs=1e-15),
        "attempts": 8,
        "failed_attempts": 4,
        "switches": 3,
        "cumulative_instabilities": 0,
    }
    assert all(type(v) in (int, float) for v in final.values())  # JSON-ready
    json.dumps(final)


def test_partial_frame_holds_only_recorded_steps():
    rec = recorded(total_steps=2)
    assert len(rec.to_frame()) == 2
    rec = MetricsRecorder(10)
    rec.record(0, 1, 0, 0, 0, 0, 0, 0, 0.0, 0)
    frame = rec.to_frame()
    assert len(frame) == 1 and frame["rohe"].iloc[0] == 100.0
    with pytest.raises(ValueError, match="empty"):
        final_metrics(MetricsRecorder(3).to_frame())


def test_bad_input_is_refused_clearly():
    rec = MetricsRecorder(2)
    with pytest.raises(ValueError, match="in order: expected t=0, got t=1"):
        rec.record(1, 0, 0, 0, 0, 0, 0, 0, 0.0, 0)
    with pytest.raises(ValueError, match="human_effort must be a non-negative integer"):
        rec.record(0, 0, 0, 0, 0, -1, 0, 0, 0.0, 0)
    with pytest.raises(ValueError, match="reward must be finite"):
        rec.record(0, 0, 0, 0, 0, 0, 0, 0, float("nan"), 0)
    rec.record(0, 0, 0, 0, 0, 0, 0, 0, 0.0, 0)
    rec.record(1, 0, 0, 0, 0, 0, 0, 0, 0.0, 0)
    with pytest.raises(ValueError, match="past total_steps=2"):
        rec.record(2, 0, 0, 0, 0, 0, 0, 0, 0.0, 0)
    with pytest.raises(ValueError, match="total_steps"):
        MetricsRecorder(0)
    with pytest.raises(ValueError, match="both n_humans and n_robots"):
        MetricsRecorder(5, n_humans=5)
    with pytest.raises(ValueError, match="lacks columns"):
        final_metrics(pd.DataFrame({"step": [0]}))


def test_parquet_roundtrip_keeps_schema(tmp_path):
    frame = recorded().to_frame()
    path = write_parquet_atomic(frame, tmp_path / "sub" / "timeseries.parquet")
    back = pd.read_parquet(path)
    pd.testing.assert_frame_equal(back, frame)
    assert os.listdir(path.parent) == ["timeseries.parquet"]  # no temp file left


def test_json_write_that_raises_leaves_no_partial_file(tmp_path):
    path = tmp_path / "summary.json"
    # json.dump streams: the first keys reach the temp file before the bad value raises.
    with pytest.raises(TypeError):
        write_json_atomic({"ok": list(range(1000)), "bad": object()}, path)
    assert os.listdir(tmp_path) == []
    write_json_atomic({"v": 1}, path)
    with pytest.raises(TypeError):
        write_json_atomic({"v": 2, "bad": {1, 2}}, path)
    assert json.loads(path.read_text()) == {"v": 1}  # previous content intact
    assert os.listdir(tmp_path) == ["summary.json"]


def test_parquet_write_that_raises_leaves_no_partial_file(tmp_path, monkeypatch):
    path = tmp_path / "timeseries.parquet"
    bad = pd.DataFrame({"a": [1, "x", object()]})  # pyarrow cannot convert mixed objects
    with pytest.raises(Exception):  # noqa: B017 (the pyarrow error type varies by version)
        write_parquet_atomic(bad, path)
    assert os.listdir(tmp_path) == []

    good = recorded().to_frame()
    write_parquet_atomic(good, path)

    def failing_replace(src, dst):
        raise OSError("disk gone")

    monkeypatch.setattr(atomic.os, "replace", failing_replace)
    with pytest.raises(OSError, match="disk gone"):
        write_parquet_atomic(good.iloc[:1], path)
    monkeypatch.undo()
    assert os.listdir(tmp_path) == ["timeseries.parquet"]
    pd.testing.assert_frame_equal(pd.read_parquet(path), good)


def test_a_pack_recorder_equals_each_job_recorded_alone():
    """Three jobs recorded in one call per step (job 1 with its own humans, job 2 stopping
    after two steps) give each job exactly the frame it gets alone."""
    from workers.metrics import MetricsError

    raw = np.array(STEPS, dtype=np.float64)  # (4 steps, 9 counters)
    shifted = [raw, raw[::-1], raw + 1]
    humans = [5, 3, 5]
    pack = MetricsRecorder(4, n_humans=humans, n_robots=100, jobs=3)
    alone = [MetricsRecorder(4, n_humans=h, n_robots=100) for h in humans]
    for t in range(4):
        jobs = np.arange(3) if t < 2 else np.arange(2)
        rows = np.stack([shifted[j][t] for j in jobs])  # (k, 9)
        s, v, hr, idle, eff, att, fail, rew, sw = rows.T
        pack.record(t, jobs=jobs, successes=s.astype(int), violations=v.astype(int),
                    hard_resets=hr.astype(int), idle=idle.astype(int),
                    human_effort=eff.astype(int), attempts=att.astype(int),
                    failed_attempts=fail.astype(int), reward=rew, switches=sw.astype(int))
        for j in jobs:
            s, v, hr, idle, eff, att, fail, rew, sw = shifted[j][t]
            alone[j].record(t, int(s), int(v), int(hr), int(idle), int(eff), int(att),
                            int(fail), float(rew), int(sw))
    for j in range(3):
        pd.testing.assert_frame_equal(pack.to_frame(j), alone[j].to_frame())
    assert len(pack.to_frame(2)) == 2
    # A job's invalid values: it records nothing, the others record theirs, the error names it.
    with pytest.raises(MetricsError, match="job 1: reward must be finite at step 4") as caught:
        pack2 = MetricsRecorder(6, jobs=3)
        for t in range(4):
            pack2.record(t, 0, 0, 0, 0, 1, 0, 0, 0.5, 0)
        pack2.record(4, 0, 0, 0, 0, np.array([1, 2, -1]), 0, 0, np.array([1.0, np.nan, 2.0]), 0)
    assert set(caught.value.failed) == {1, 2}
    assert "job 2: human_effort must be a non-negative integer at step 4, got -1" in str(
        caught.value)
    assert [len(pack2.to_frame(j)) for j in range(3)] == [5, 4, 4]
    assert pack2.to_frame(0)["human_effort"].tolist() == [1, 1, 1, 1, 1]
