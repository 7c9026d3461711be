"""The claims report: each verdict on data where it is known by construction, the
statistical rule's edges, and the files `aggregate` writes."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest
from synthetic_sweep import make_spec, make_sweep

from pipeline.read.aggregate import aggregate_sweep
from pipeline.read.claims import combine, evaluate_claims, evidence_of
from pipeline.read.intervals import Interval, bootstrap, log2_slope, mean_interval
from pipeline.read.results import main_variant, variant_of


def frame_of(cells: dict[tuple, list[float]], metric_pairs: bool = False,
             **fields) -> pd.DataFrame:
    """One row per seed of each cell {(task, network, policy, extra fields...): values}.
    Values are RoHE (and cumulative success = 10 x RoHE unless `metric_pairs`, then
    each value is a (rohe, success) pair)."""
    rows = []
    for key, values in cells.items():
        task, network, policy, *extra = key
        extra_fields = dict(extra[0]) if extra else {}
        for seed, value in enumerate(values):
            rohe, success = value if metric_pairs else (value, 10.0 * value)
            spec = make_spec(task, network, policy, seed, **{**fields, **extra_fields})
            rows.append({"job_id": spec["job_id"], "task": task, "network": network,
                         "policy": policy, "seed": seed, "variant": variant_of(spec),
                         "n_robots": spec["n_robots"], "n_humans": spec["n_humans"],
                         "steps": spec["steps"], "t_T": spec["t_T"], "t_R": spec["t_R"],
                         "rohe": float(rohe), "cumulative_success": float(success)})
    return pd.DataFrame(rows).drop_duplicates("job_id")  # stages share their default job


def claims(frame: pd.DataFrame) -> dict[str, dict]:
    result = evaluate_claims(frame, main_variant(frame["variant"].tolist()))
    return {c["id"]: c for c in result["claims"]}


def part(claim: dict, **match) -> dict:
    found = [p for p in claim["parts"] if all(p.get(k) == v for k, v in match.items())]
    assert len(found) == 1, found
    return found[0]


# --- the rule --------------------------------------------------------------------------------

def test_evidence_rule_edges():
    assert evidence_of(Interval(1.0, 0.1, 2.0), +1) == "shown"
    assert evidence_of(Interval(-1.0, -2.0, -0.1), +1) == "contradicted"
    assert evidence_of(Interval(0.5, 0.0, 1.0), +1) == "inconclusive"  # touching 0
    assert evidence_of(Interval(-1.0, -2.0, -0.1), -1) == "shown"  # the paper expects < 0
    assert evidence_of(Interval(1.0, 0.1, 2.0), -1) == "contradicted"
    verdicts = [{"verdict": v} for v in ("holds", "not testable")]
    assert combine(verdicts) == "holds"
    assert combine(verdicts + [{"verdict": "does not hold"}]) == "does not hold"
    assert combine([{"verdict": "not testable"}]) == "not testable"


def test_bootstrap_is_fixed_and_exact_for_two_seeds():
    a = mean_interval(np.array([1.0, 3.0]))
    assert (a.estimate, a.low, a.high) == (2.0, 1.0, 3.0)  # 2 seeds: the range
    b = bootstrap({"x": np.array([1.0, 2.0, 7.0]), "y": np.array([0.0, 1.0])},
                  lambda m: m["x"] - m["y"])
    c = bootstrap({"y": np.array([0.0, 1.0]), "x": np.array([1.0, 2.0, 7.0])},
                  lambda m: m["x"] - m["y"])
    assert b == c  # groups are drawn in name order, from a fixed seed
    assert b.estimate == pytest.approx(10.0 / 3 - 0.5)
    assert -1.0 <= b.low < b.estimate < b.high <= 7.0
    slope = log2_slope(np.array([1.0, 2.0, 4.0, 8.0]))
    assert slope(np.array([5.0, 4.0, 3.0, 2.0])) == pytest.approx(-1.0)  # per doubling


# --- (a) -------------------------------------------------------------------------------------

NETS = ("always", "mixed_scarce")


def grid(task: str, values: dict[str, list[float]], networks=NETS, **extra) -> dict:
    return {(task, n, p): v for n in networks for p, v in values.items()}


def test_claim_a_each_verdict():
    holds = grid("ball_balance", {"asa": [10, 11, 12], "n_asa": [8, 9, 9], "fd": [5, 6, 7],
                                  "random": [1, 2, 3]})
    c = claims(frame_of(holds))["a"]
    p = part(c, task="ball_balance")
    assert (p["evidence"], p["verdict"], c["verdict"]) == ("shown", "holds", "holds")
    assert p["best_ours"] == "asa" and p["best_baseline"] == "fd"
    assert p["difference"]["estimate"] == pytest.approx(5.0)
    assert p["networks"] == list(NETS)
    assert p["paper_table1"]["best_ours"] == "asa"  # 8.15 vs FD 4.28 among our policies
    assert p["paper_table1"]["difference"] == pytest.approx(8.15 - 4.28)
    assert sorted(c["not_tested"]) == [f"{t}: no {t} jobs in this sweep"
                                       for t in ("allegro_hand", "anymal", "humanoid")]

    contradicted = grid("ball_balance", {"asa": [5, 6, 7], "fd": [10, 11, 12]})
    p = part(claims(frame_of(contradicted))["a"], task="ball_balance")
    assert (p["evidence"], p["verdict"]) == ("contradicted", "does not hold")

    overlapping = grid("ball_balance", {"asa": [5, 9, 13], "fd": [8, 9, 10]})
    c = claims(frame_of(overlapping))["a"]
    p = part(c, task="ball_balance")
    assert (p["evidence"], p["verdict"], c["verdict"]) == ("inconclusive", "does not hold",
                                                           "does not hold")
    assert p["difference"]["low"] < 0 < p["difference"]["high"]

    one_seed = grid("ball_balance", {"asa": [10], "fd": [5]})
    c = claims(frame_of(one_seed))["a"]
    assert c["verdict"] == "not testable"
    assert "fewer than 2 seeds" in part(c, task="ball_balance")["missing"]

    no_baseline = grid("ball_balance", {"asa": [10, 11], "n_asa": [5, 6]})
    assert "at least one baseline" in part(claims(frame_of(no_baseline))["a"],
                                           task="ball_balance")["missing"]


def test_claim_a_one_failing_task_fails_the_claim_and_networks_are_common():
    cells = {**grid("ball_balance", {"asa": [10, 11], "fd": [5, 6]}),
             **grid("allegro_hand", {"asa": [5, 6], "fd": [10, 11]}),
             ("allegro_hand", "ookla", "fd"): [100.0, 100.0]}  # only FD ran on ookla
    c = claims(frame_of(cells))["a"]
    assert c["verdict"] == "does not hold"
    p = part(c, task="allegro_hand")
    assert p["networks"] == list(NETS) and p["networks_left_out"] == ["ookla"]
    assert p["difference"]["estimate"] == pytest.approx(-5.0)  # ookla left out


# --- (b) -------------------------------------------------------------------------------------

def test_claim_b_each_verdict():
    def run(asa, n_asa, network="changing_scarce"):
        cells = {("ball_balance", network, "asa"): asa, ("ball_balance", network, "n_asa"): n_asa,
                 ("ball_balance", "always", "asa"): [1, 1]}
        return claims(frame_of(cells))["b"]

    c = run([4, 5, 6], [1, 2, 2])
    p = part(c, task="ball_balance")
    assert (p["verdict"], c["verdict"]) == ("holds", "holds")
    assert p["difference"]["estimate"] == pytest.approx(5.0 - 5.0 / 3)
    assert p["paper_table3"]["rohe"] == {"asa": 4.81, "n_asa": 1.51}
    assert run([1, 2, 2], [4, 5, 6])["verdict"] == "does not hold"
    assert part(run([1, 5, 9], [4, 5, 6]), task="ball_balance")["evidence"] == "inconclusive"
    c = run([4, 5], [1, 2], network="mixed_scarce")
    assert c["verdict"] == "not testable"
    assert ("ball_balance: no changing_scarce jobs of ASA, n-ASA on ball_balance"
            in c["not_tested"])


# --- (c) and (d) -----------------------------------------------------------------------------

def ablation(field: str, values: dict[int, list[tuple[float, float]]], policy="asa",
             network="always") -> dict:
    return {("ball_balance", network, policy, ((field, v),)): seeds for v, seeds in values.items()}


def test_claim_c_each_verdict():
    # RoHE falls and success rises with n_humans: holds.
    good = ablation("n_humans", {1: [(9, 10), (10, 11)], 2: [(7, 20), (8, 21)],
                                 4: [(5, 30), (6, 31)], 8: [(3, 40), (4, 41)]})
    c = claims(frame_of(good, metric_pairs=True))["c"]
    rohe = part(c, task="ball_balance", metric="rohe")
    success = part(c, task="ball_balance", metric="cumulative_success")
    assert (rohe["verdict"], success["verdict"], c["verdict"]) == ("holds", "holds", "holds")
    assert rohe["difference"]["estimate"] == pytest.approx(-2.0)  # per doubling
    assert success["difference"]["estimate"] == pytest.approx(10.0)
    assert rohe["values"] == [1, 2, 4, 8] and rohe["policy"] == "asa"
    # Success falls too: the success part is contradicted, the claim does not hold.
    bad = ablation("n_humans", {1: [(9, 40), (10, 41)], 8: [(3, 10), (4, 11)]})
    c = claims(frame_of(bad, metric_pairs=True))["c"]
    assert part(c, task="ball_balance", metric="cumulative_success")["evidence"] == "contradicted"
    assert c["verdict"] == "does not hold"
    # No n_humans variation: not testable, and the stage to run is named.
    flat = {("ball_balance", "always", "asa"): [(1, 1), (2, 2)]}
    c = claims(frame_of(flat, metric_pairs=True))["c"]
    assert c["verdict"] == "not testable"
    assert "--stage n_human" in c["not_tested"][0]


def test_claim_d_each_verdict_and_another_pair_is_flagged():
    falls = {1: [(9, 40), (10, 41)], 5: [(6, 30), (7, 31)], 25: [(3, 20), (4, 21)]}
    both = {**ablation("t_T", falls), **ablation("t_R", falls)}
    c = claims(frame_of(both, metric_pairs=True))["d"]
    assert c["verdict"] == "holds" and len(c["tested"]) == 4
    # t_R helps RoHE: does not hold; t_T alone untested parts stay listed.
    rises = {1: [(3, 20), (4, 21)], 25: [(9, 40), (10, 41)]}
    c = claims(frame_of({**ablation("t_T", falls), **ablation("t_R", rises)},
                        metric_pairs=True))["d"]
    assert c["verdict"] == "does not hold"
    assert part(c, field="t_R", task="ball_balance", metric="rohe")["evidence"] == "contradicted"
    c = claims(frame_of(ablation("t_T", falls, policy="fd", network="mixed_scarce"),
                        metric_pairs=True))["d"]
    p = part(c, field="t_T", task="ball_balance", metric="rohe")
    assert p["verdict"] == "holds" and "FD on mixed_scarce" in p["note"]
    assert part(c, field="t_R", task="ball_balance", metric="rohe")["verdict"] == "not testable"


# --- the files -------------------------------------------------------------------------------

def test_aggregate_writes_claims_files(tmp_path):
    make_sweep(tmp_path, tasks=("ball_balance",), policies=("fd", "n_asa", "asa"),
               networks=("always", "changing_scarce"), seeds=(0, 1))
    aggregate_sweep(tmp_path, figures=False)
    data = json.loads((tmp_path / "tables" / "claims.json").read_text())
    assert [c["id"] for c in data] == ["a", "b", "c", "d"]
    for c in data:
        assert c["verdict"] in ("holds", "does not hold", "not testable")
        assert c["statement"] and "2 of 5 networks (always, changing_scarce)" in c["scope"]
    assert data[2]["verdict"] == data[3]["verdict"] == "not testable"
    assert data[0]["verdict"] != "not testable" and data[1]["verdict"] != "not testable"
    md = (tmp_path / "tables" / "claims.md").read_text()
    assert "## (a)" in md and "Rule:" in md and "2 seeds (paper: 3)" in md
    first = (tmp_path / "tables" / "claims.json").read_bytes()
    aggregate_sweep(tmp_path, figures=False)
    assert (tmp_path / "tables" / "claims.json").read_bytes() == first
    compare = (tmp_path / "tables" / "paper_comparison.md").read_text()
    assert "ours: 1 of 4 tasks (ball_balance), mean over 2 of 5 networks" in compare
