"""The claims report: each verdict on data where it is known by construction, the
statistical rule's edges, and the files `aggregate` writes."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest
from synthetic_sweep import make_spec, make_sweep

from pipeline.read.aggregate import aggregate_sweep
from pipeline.read.claims import (
    claims_outputs,
    combine,
    evaluate_claims,
    saturation,
    verdict_of,
)
from pipeline.read.intervals import Interval, bootstrap, log2_slope, mean_interval
from pipeline.read.results import JobResult, main_variant, variant_of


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

def test_verdict_rule_edges():
    assert verdict_of(Interval(1.0, 0.1, 2.0), +1) == "holds"
    assert verdict_of(Interval(-1.0, -2.0, -0.1), +1) == "contradicted"
    assert verdict_of(Interval(0.5, 0.0, 1.0), +1) == "inconclusive"  # touching 0
    assert verdict_of(Interval(-1.0, -2.0, -0.1), -1) == "holds"  # the paper expects < 0
    assert verdict_of(Interval(1.0, 0.1, 2.0), -1) == "contradicted"
    v = {k: {"verdict": k} for k in ("holds", "contradicted", "inconclusive", "not testable")}
    assert combine([v["holds"], v["not testable"]]) == "holds"
    assert combine([v["holds"], v["inconclusive"], v["not testable"]]) == "inconclusive"
    assert combine([v["holds"], v["inconclusive"], v["contradicted"]]) == "contradicted"
    assert combine([v["not testable"], v["not testable"]]) == "not testable"
    assert combine([]) == "not testable"


def test_saturation_edges():
    assert saturation({"asa": 100.0, "fd": 95.0})["saturated"]  # exactly 5% below the best
    assert not saturation({"asa": 100.0, "fd": 94.9})["saturated"]
    assert saturation({"asa": 0.0, "fd": 0.0})["saturated"]  # no success at all
    assert not saturation({"asa": 100.0})["saturated"]  # one policy: nothing to compare
    info = saturation({"asa": 100.0, "fd": 97.0, "random": 96.0})
    assert (info["lowest"], info["highest"], info["n_groups"]) == ("random", "asa", 3)


def test_bootstrap_is_fixed_and_exact_for_two_seeds():
    a = mean_interval(np.array([1.0, 3.0]))
    assert (a.estimate, a.low, a.high) == (2.0, 1.0, 3.0)  # 2 seeds: the range
    three = mean_interval(np.array([1.0, 2.0, 7.0]))
    assert (three.low, three.high) == (1.0, 7.0)  # 3 seeds: the range too (SEEDS_NOTE)
    b = bootstrap({"x": np.array([1.0, 2.0, 7.0]), "y": np.array([0.0, 1.0])},
                  lambda m: m["x"] - m["y"])
    c = bootstrap({"y": np.array([0.0, 1.0]), "x": np.array([1.0, 2.0, 7.0])},
                  lambda m: m["x"] - m["y"])
    assert b == c  # groups are drawn in name order, from a fixed seed
    assert b.estimate == pytest.approx(10.0 / 3 - 0.5)
    assert -1.0 <= b.low < b.estimate < b.high <= 7.0
    slope = log2_slope(np.array([1.0, 2.0, 4.0, 8.0]))
    assert slope(np.array([5.0, 4.0, 3.0, 2.0])) == pytest.approx(-1.0)  # per doubling


# --- sweeps with job curves: (success, effort) per seed ------------------------------------

STEPS = 100


def sweep_of(cells: dict[tuple[str, str, str], list[tuple[float, float]]]):
    """(frame, jobs) of cells {(task, network, policy): [(final success, final effort) per
    seed]}: RoHE = 100 S / (1 + E), and each job's curve is a straight line from (0, 0) to
    (E, S), so its success within a budget B is S x min(B / E, 1)."""
    rows, jobs = [], []
    t = np.arange(STEPS, dtype=np.int64)
    for (task, network, policy), seeds in cells.items():
        for seed, (success, effort) in enumerate(seeds):
            spec = make_spec(task, network, policy, seed)
            rows.append({"job_id": spec["job_id"], "task": task, "network": network,
                         "policy": policy, "seed": seed, "variant": variant_of(spec),
                         "n_robots": spec["n_robots"], "n_humans": spec["n_humans"],
                         "steps": spec["steps"], "t_T": spec["t_T"], "t_R": spec["t_R"],
                         "rohe": 100.0 * success / (1.0 + effort),
                         "cumulative_success": float(success)})
            frac = (t + 1.0) / STEPS
            jobs.append(JobResult(spec["job_id"], spec, STEPS, {}, t,
                                  {"cum_human_effort": effort * frac,
                                   "cum_successes": success * frac}))
    return pd.DataFrame(rows), jobs


def evaluated(cells, with_jobs: bool = True) -> dict[str, dict]:
    frame, jobs = sweep_of(cells)
    result = evaluate_claims(frame, main_variant(frame["variant"].tolist()),
                             jobs if with_jobs else None)
    return {c["id"]: c for c in result["claims"]}


def report_files(cells) -> tuple[list[dict], str]:
    """What `aggregate` writes: claims.json (parsed strictly) and claims.md."""
    frame, jobs = sweep_of(cells)
    out = claims_outputs(frame, main_variant(frame["variant"].tolist()), "synthetic", jobs)

    def strict(token):
        raise ValueError(f"non-strict JSON constant {token}")

    return json.loads(out["claims.json"], parse_constant=strict), out["claims.md"]


def section(md: str, claim_id: str) -> str:
    start = md.index(f"## ({claim_id})")
    end = md.find("\n## (", start + 1)
    return md[start:] if end < 0 else md[start:end]


def seeds(*pairs) -> list[tuple[float, float]]:
    return list(pairs)


NETS = ("always", "mixed_scarce")


def grid(task: str, values: dict[str, list], networks=NETS) -> dict:
    return {(task, n, p): v for n in networks for p, v in values.items()}


# Each verdict of claim (a), by construction. Effort 50 everywhere unless said.
A_HOLDS = grid("ball_balance", {
    "asa": seeds((100, 50), (104, 50), (108, 50)), "n_asa": seeds((90, 50), (92, 50), (94, 50)),
    "fd": seeds((60, 100), (62, 100), (64, 100)), "random": seeds((20, 50), (21, 50), (22, 50))})
A_CONTRADICTED = grid("ball_balance", {
    "asa": seeds((50, 50), (52, 50), (54, 50)), "fd": seeds((100, 50), (102, 50), (104, 50))})
A_INCONCLUSIVE = grid("ball_balance", {
    "asa": seeds((70, 50), (110, 50), (150, 50)), "fd": seeds((95, 50), (100, 50), (105, 50))})
# Success saturated (every policy within 5% of the best): ASA's RoHE lead is effort alone.
A_SATURATED = grid("ball_balance", {
    "asa": seeds((100, 10), (101, 10), (102, 10)), "fd": seeds((98, 100), (99, 100), (100, 100)),
    "random": seeds((97, 100), (98, 100), (99, 100))})
A_ONE_SEED = grid("ball_balance", {"asa": seeds((100, 50)), "fd": seeds((50, 50))})


def test_claim_a_holds_on_each_metric():
    c = evaluated(A_HOLDS)["a"]
    assert c["verdict"] == "holds" and c["counts"]["holds"] == 3
    rohe = part(c, task="ball_balance", metric="rohe")
    success = part(c, task="ball_balance", metric="cumulative_success")
    effort = part(c, task="ball_balance", metric="success_at_equal_effort")
    assert rohe["verdict"] == success["verdict"] == effort["verdict"] == "holds"
    assert rohe["best_ours"] == "asa" and rohe["best_baseline"] == "fd"
    assert rohe["difference"]["estimate"] == pytest.approx(100 * 104 / 51 - 100 * 62 / 101)
    assert success["best_baseline"] == "fd"
    assert success["difference"]["estimate"] == pytest.approx(104 - 62)
    # Budget 50 (the smallest final effort): FD, with effort 100, had half its success.
    assert effort["best_baseline"] == "fd"
    assert effort["means"]["fd"]["estimate"] == pytest.approx(31.0)
    assert effort["means"]["random"]["estimate"] == pytest.approx(21.0)
    assert effort["difference"]["estimate"] == pytest.approx(104 - 31)
    assert rohe["networks"] == list(NETS) and "networks_saturated" not in rohe
    assert rohe["paper_table1"]["best_ours"] == "asa"  # 8.15 vs FD 4.28 among our policies
    assert success["paper_table1"]["values"]["asa"] == pytest.approx(1636.53)
    assert rohe["n_seeds"] == {"min": 3, "max": 3} and c["n_seeds"] == {"min": 3, "max": 3}
    assert c["seeds"].startswith("rests on 3 seeds per group")
    assert sorted(c["not_tested"])[0] == "allegro_hand / cumulative_success: no allegro_hand " \
                                         "jobs in this sweep"


def test_claim_a_contradicted_and_inconclusive():
    c = evaluated(A_CONTRADICTED)["a"]
    assert c["verdict"] == "contradicted"
    assert [p["verdict"] for p in c["parts"] if p["task"] == "ball_balance"] == [
        "contradicted"] * 3
    c = evaluated(A_INCONCLUSIVE)["a"]
    p = part(c, task="ball_balance", metric="rohe")
    assert (p["verdict"], c["verdict"]) == ("inconclusive", "inconclusive")
    assert p["difference"]["low"] < 0 < p["difference"]["high"]
    # One contradicted part makes the claim contradicted, whatever the others say.
    c = evaluated({**A_HOLDS, **grid("humanoid", {
        "asa": seeds((50, 50), (52, 50), (54, 50)), "fd": seeds((100, 50), (102, 50),
                                                                (104, 50))})})["a"]
    assert c["verdict"] == "contradicted" and c["counts"]["holds"] == 3


def test_claim_a_saturated_success_is_not_testable_on_rohe():
    c = evaluated(A_SATURATED)["a"]
    rohe = part(c, task="ball_balance", metric="rohe")
    success = part(c, task="ball_balance", metric="cumulative_success")
    assert rohe["verdict"] == success["verdict"] == "not testable"
    assert rohe["not_testable"] == "saturated" and rohe["networks_saturated"] == list(NETS)
    assert "cumulative success saturated" in rohe["reason"] and "within 5%" in rohe["reason"]
    assert "Random 98.00 to ASA 101.00" in rohe["reason"]
    # Without the saturation rule ASA's RoHE (918) would beat FD's (98) by calling less:
    assert rohe["paper_table1"]["best_ours"] == "asa"
    # At equal effort (budget 10) FD and Random had a tenth of their success: that holds.
    effort = part(c, task="ball_balance", metric="success_at_equal_effort")
    assert effort["verdict"] == "holds"
    assert effort["difference"]["estimate"] == pytest.approx(101 - 9.9)
    assert c["verdict"] == "holds"
    # One network saturated, the other not: RoHE is judged on the other alone.
    mixed = {**{k: v for k, v in A_SATURATED.items() if k[1] == "always"},
             **{k: v for k, v in A_HOLDS.items() if k[1] == "mixed_scarce"
                and k[2] in ("asa", "fd", "random")}}
    p = part(evaluated(mixed)["a"], task="ball_balance", metric="rohe")
    assert p["networks"] == ["mixed_scarce"] and p["networks_saturated"] == ["always"]
    assert p["verdict"] == "holds"
    assert p["difference"]["estimate"] == pytest.approx(100 * 104 / 51 - 100 * 62 / 101)


def test_claim_a_not_testable_when_data_is_missing():
    c = evaluated(A_ONE_SEED)["a"]
    assert c["verdict"] == "not testable" and c["n_seeds"] is None
    p = part(c, task="ball_balance", metric="rohe")
    assert p["not_testable"] == "missing" and "fewer than 2 seeds" in p["reason"]
    no_baseline = grid("ball_balance", {"asa": seeds((10, 5), (11, 5)),
                                        "n_asa": seeds((5, 5), (6, 5))})
    assert "at least one baseline" in part(evaluated(no_baseline)["a"], task="ball_balance",
                                           metric="rohe")["reason"]
    c = evaluated(A_HOLDS, with_jobs=False)["a"]
    assert part(c, task="ball_balance", metric="success_at_equal_effort")["reason"] == \
        "no job curves given"
    assert c["verdict"] == "holds"  # its RoHE and success parts still hold


def test_claim_a_networks_are_common():
    cells = {**grid("allegro_hand", {"asa": seeds((50, 50), (52, 50)),
                                     "fd": seeds((100, 50), (102, 50))}),
             ("allegro_hand", "ookla", "fd"): seeds((1, 50), (1, 50))}  # only FD on ookla
    p = part(evaluated(cells)["a"], task="allegro_hand", metric="cumulative_success")
    assert p["networks"] == list(NETS) and p["networks_left_out"] == ["ookla"]
    assert p["difference"]["estimate"] == pytest.approx(-50.0)  # ookla left out
    assert p["verdict"] == "contradicted"


# --- (b) -------------------------------------------------------------------------------------

def cs(**policies) -> dict:
    return {("ball_balance", "changing_scarce", p): v for p, v in policies.items()}


def test_claim_b_against_each_opponent():
    # ASA beats n-ASA and n-FD, FD beats ASA: contradicted.
    c = evaluated(cs(asa=seeds((100, 50), (102, 50), (104, 50)),
                     n_asa=seeds((60, 50), (61, 50), (62, 50)),
                     n_fd=seeds((40, 50), (41, 50), (42, 50)),
                     fd=seeds((150, 50), (152, 50), (154, 50))))["b"]
    verdicts = {p["opponent"]: p["verdict"] for p in c["parts"] if p["task"] == "ball_balance"}
    assert verdicts == {"n_asa": "holds", "n_fd": "holds", "fd": "contradicted"}
    assert c["verdict"] == "contradicted"
    p = part(c, task="ball_balance", opponent="n_fd")
    assert p["difference"]["estimate"] == pytest.approx(100 * (102 - 41) / 51)
    assert p["paper_table3"]["rohe"] == {"asa": 4.81, "n_fd": 0.43}
    assert part(c, task="ball_balance", opponent="n_asa")["paper_table3"]["rohe"] == {
        "asa": 4.81, "n_asa": 1.51}
    assert "ball_balance / ASA vs FD" in c["tested"]


def test_claim_b_inconclusive_missing_and_saturated():
    c = evaluated(cs(asa=seeds((60, 50), (100, 50), (140, 50)),
                     n_asa=seeds((80, 50), (85, 50), (90, 50))))["b"]
    assert part(c, task="ball_balance", opponent="n_asa")["verdict"] == "inconclusive"
    assert c["verdict"] == "inconclusive"  # n-FD and FD not testable: not run
    assert "ball_balance / ASA vs n-FD: no changing_scarce jobs of n-FD on ball_balance" \
        in c["not_tested"]
    c = evaluated(cs(asa=seeds((100, 10), (101, 10)), fd=seeds((99, 90), (100, 90))))["b"]
    p = part(c, task="ball_balance", opponent="fd")
    assert (p["verdict"], p["not_testable"]) == ("not testable", "saturated")
    assert c["verdict"] == "not testable"
    c = evaluated({("ball_balance", "mixed_scarce", "asa"): seeds((4, 5), (5, 5)),
                   ("ball_balance", "mixed_scarce", "fd"): seeds((1, 5), (2, 5))})["b"]
    assert c["verdict"] == "not testable"
    assert all(p["not_testable"] == "missing" for p in c["parts"])


# --- the report gives each verdict -------------------------------------------------------------

@pytest.mark.parametrize(("cells", "verdict", "shown"), [
    (A_HOLDS, "holds", "| **holds** |"),
    (A_CONTRADICTED, "contradicted", "| **contradicted** |"),
    (A_INCONCLUSIVE, "inconclusive", "| **inconclusive** |"),
    (A_ONE_SEED, "not testable", "fewer than 2 seeds"),
])
def test_report_gives_each_verdict(cells, verdict, shown):
    data, md = report_files(cells)
    a = {c["id"]: c for c in data}["a"]
    assert a["verdict"] == verdict
    assert {p["verdict"] for p in a["parts"] if p["task"] == "ball_balance"} == {verdict}
    text = section(md, "a")
    assert f"Verdict: **{verdict}**" in text and shown in text
    assert a["rule"]["verdicts"] == ["holds", "contradicted", "inconclusive", "not testable"]
    assert "3 seeds: 10)" in a["rule"]["seeds_note"] and "Seeds: What a few seeds" in md


def test_report_shows_saturation():
    data, md = report_files(A_SATURATED)
    a = {c["id"]: c for c in data}["a"]
    rohe = part(a, task="ball_balance", metric="rohe")
    assert rohe["not_testable"] == "saturated"
    text = section(md, "a")
    assert "Not testable from this sweep:" in text
    assert ("ball_balance / rohe, ball_balance / cumulative_success: cumulative success "
            "saturated, every group within 5% of the best") in text
    assert "ball_balance / success_at_equal_effort" not in text.split("Not testable")[1]
    assert "rests on 3 seeds per group (see the note on few seeds)" in text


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
    # Success falls too: the success part is contradicted, and so is the claim.
    bad = ablation("n_humans", {1: [(9, 40), (10, 41)], 8: [(3, 10), (4, 11)]})
    c = claims(frame_of(bad, metric_pairs=True))["c"]
    assert part(c, task="ball_balance", metric="cumulative_success")["verdict"] == "contradicted"
    assert part(c, task="ball_balance", metric="rohe")["verdict"] == "holds"
    assert c["verdict"] == "contradicted"
    # No n_humans variation: not testable, and the stage to run is named.
    flat = {("ball_balance", "always", "asa"): [(1, 1), (2, 2)]}
    c = claims(frame_of(flat, metric_pairs=True))["c"]
    assert c["verdict"] == "not testable"
    assert "--stage n_human" in c["not_tested"][0]
    # Success within 5% across the values (36.5 to 37.5): RoHE falls on effort alone.
    flat_success = ablation("n_humans", {1: [(9, 37), (10, 38)], 8: [(3, 36), (4, 37)]})
    c = claims(frame_of(flat_success, metric_pairs=True))["c"]
    for metric in ("rohe", "cumulative_success"):
        p = part(c, task="ball_balance", metric=metric)
        assert (p["verdict"], p["not_testable"]) == ("not testable", "saturated")
        assert "n_humans = 8 36.50 to n_humans = 1 37.50" in p["reason"]
    assert c["verdict"] == "not testable"


def test_claim_d_each_verdict_and_another_pair_is_flagged():
    falls = {1: [(9, 40), (10, 41)], 5: [(6, 30), (7, 31)], 25: [(3, 20), (4, 21)]}
    both = {**ablation("t_T", falls), **ablation("t_R", falls)}
    c = claims(frame_of(both, metric_pairs=True))["d"]
    assert c["verdict"] == "holds" and len(c["tested"]) == 4
    # t_R helps RoHE: contradicted; t_T alone: untested parts stay listed.
    rises = {1: [(3, 20), (4, 21)], 25: [(9, 40), (10, 41)]}
    c = claims(frame_of({**ablation("t_T", falls), **ablation("t_R", rises)},
                        metric_pairs=True))["d"]
    assert c["verdict"] == "contradicted"
    assert part(c, field="t_R", task="ball_balance", metric="rohe")["verdict"] == "contradicted"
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
        assert c["verdict"] in ("holds", "contradicted", "inconclusive", "not testable")
        assert c["statement"] and "2 of 5 networks (always, changing_scarce)" in c["scope"]
    assert data[2]["verdict"] == data[3]["verdict"] == "not testable"
    assert data[0]["verdict"] != "not testable" and data[1]["verdict"] != "not testable"
    md = (tmp_path / "tables" / "claims.md").read_text()
    assert "## (a)" in md and "Rule:" in md and "2 seeds (paper: 3)" in md
    assert "Seeds: What a few seeds can show" in md
    assert data[0]["n_seeds"] == {"min": 2, "max": 2}
    # The synthetic jobs have curves: claim (a) is judged at equal effort too.
    effort = [p for p in data[0]["parts"] if p["task"] == "ball_balance"
              and p["metric"] == "success_at_equal_effort"]
    assert len(effort) == 1 and effort[0]["verdict"] != "not testable"
    first = (tmp_path / "tables" / "claims.json").read_bytes()
    aggregate_sweep(tmp_path, figures=False)
    assert (tmp_path / "tables" / "claims.json").read_bytes() == first
    compare = (tmp_path / "tables" / "paper_comparison.md").read_text()
    assert "ours: 1 of 4 tasks (ball_balance), mean over 2 of 5 networks" in compare
