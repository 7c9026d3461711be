"""The paper's four claims (and one of ours on fleet scale), tested on a sweep's data
(written by `fleetpipe aggregate` as tables/claims.md and tables/claims.json).

(a) ASA or n-ASA is the best policy on each task, averaged over networks (Table 1): in
    RoHE, in cumulative success, and in success at equal human effort.
(b) ASA beats n-ASA, n-FD and FD on changing_scarce (section 5, Fig. 3 row 5).
(c) With more humans RoHE falls and cumulative success rises (A.6, Figure 11).
(d) Larger t_T and t_R hurt: RoHE and cumulative success fall (A.6, Figures 12 and 13).
(e) Beyond the paper, only in a sweep that holds the scale stage (configs/scale.yaml, at
    least two fleet sizes N with H = N / 20): ASA's RoHE lead over FD holds at every N.

The rule. Each claim splits into parts. A part is a difference in the paper's direction
with a 95% seed-level interval (`pipeline.read.intervals.bootstrap`: each policy's, or
ablation value's, seeds resampled independently, with a fixed generator seed):
- (a) per task and metric: the best of {ASA, n-ASA} minus the best baseline, each seed's
  value averaged over the networks every policy of the task ran (Table 1's procedure on a
  common set of networks). Metrics: RoHE; cumulative success; success at equal effort,
  the success within the panel's base effort budget (the smallest final effort of any job
  of the task x network that called a human: `pipeline.read.effort.seed_success_at_effort`,
  the last column of tables/effort_matched.md);
- (b) per task and opponent (n-ASA, n-FD, FD): ASA minus the opponent, RoHE on
  changing_scarce;
- (c), (d) the least-squares slope of the per-value mean against log2(value) (the change
  per doubling of n_humans, t_T or t_R), for ASA on `always` when the sweep has it (the
  paper's ablation), else the policy/network pair with the most ablation jobs (flagged).
- (e) per task, network and N: ASA minus FD, RoHE (`scale_rows`: the jobs that differ
  from the main variant in n_robots and n_humans alone, n_humans = n_robots / 20).

Saturation. A metric is saturated on a task and network when the sweep ran at least two
policies there and every policy's mean over seeds is within 5% of the best policy's
(lowest mean >= 0.95 x highest; no success at all counts as saturated). For the ablations
the groups are the values of the varied field instead of the policies. RoHE = 100 S /
(1 + E): where cumulative success is saturated, RoHE ranks policies by human effort alone.
So the RoHE and the cumulative-success parts leave out the networks where cumulative
success is saturated (listed as `networks_saturated`); the equal-effort part leaves out
those where its own metric is. A part with every network left out (an ablation part whose
values' cumulative success is saturated) is not testable, with the saturation shown.

Verdict of a part:
- "holds": the interval lies strictly on the paper's side of 0;
- "contradicted": it lies strictly on the other side;
- "inconclusive": it contains 0 (an interval touching 0 contains it);
- "not testable": the sweep lacks what the part needs (a task, a network, a policy, an
  ablation field, job curves, or a second seed: one seed gives no interval), or the metric
  is saturated. `not_testable` says which ("missing" or "saturated"), `reason` why.
Verdict of a claim: "contradicted" when any part is contradicted; else "holds" when every
testable part holds; "inconclusive" when some testable part is inconclusive; "not
testable" when no part is testable. The parts the sweep could not test are listed with the
reason, and each claim says how many seeds per group its tested parts rest on.

The paper's side: the same statistic on the paper's tables (Table 1 for (a), both as
published and as the mean of Table 3 over our networks; Table 3 for (b)); the paper has no
effort-matched numbers; (c) and (d) quote the appendix (the figures are not transcribed);
(e) has the paper's Table 3 at N = 100 alone.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from typing import Any

import numpy as np
import pandas as pd

from pipeline.read.effort import seed_success_at_effort
from pipeline.read.intervals import CONFIDENCE, N_RESAMPLES, SEED, Interval, bootstrap, log2_slope
from pipeline.read.labels import label as _label
from pipeline.read.labels import ordered
from pipeline.read.results import OURS, POLICIES, TASKS, reference_tables
from pipeline.read.scope import scope

MIN_SEEDS = 2
SATURATION = 0.05  # every group within 5% of the best: the metric is saturated
VERDICTS = ("holds", "contradicted", "inconclusive", "not testable")
EFFORT = "success_at_equal_effort"
A_METRICS = ("rohe", "cumulative_success", EFFORT)
B_OPPONENTS = ("n_asa", "n_fd", "fd")
STATEMENTS = {
    "a": "ASA or n-ASA is the best policy on each task, averaged over networks: in RoHE, in "
         "cumulative success and at equal human effort.",
    "b": "ASA beats n-ASA, n-FD and FD (RoHE) on the changing_scarce network.",
    "c": "With more humans, RoHE falls and cumulative success rises (ASA, always).",
    "d": "Larger t_T and larger t_R hurt: RoHE and cumulative success fall (ASA, always).",
    "e": "ASA's RoHE lead over FD holds at every fleet size N (H = N / 20 humans), on every "
         "network (beyond the paper).",
}
PAPER_SOURCES = {
    "a": "Table 1 (RoHE and cumulative success; the paper has no effort-matched numbers); "
         "section 5: 'our ASA and n-ASA policies outperform other baselines in all "
         "environments'",
    "b": "Section 5 and Fig. 3 row 5: 'the ASA policy consistently outperforms n-ASA, n-FD, "
         "and FD' on Changing-Scarce (numbers: Table 3)",
    "c": "A.6, Fig. 11: 'despite the cumulative success values rising with more supervisors, "
         "the RoHE values tend to decrease'",
    "d": "A.6, Figs. 12-13: long t_T 'results in lower RoHE and cumulative success values'; "
         "'as the hard reset time increases, the fleet performance decreases'",
    "e": "beyond the paper, which has N = 100 and H = 5 alone (Table 3: ASA vs FD there); "
         "the scale stage, configs/scale.yaml",
}
# Ablation claims: field -> [(metric, the paper's sign of the slope)].
ABLATION_CLAIMS = {"c": {"n_humans": (("rohe", -1), ("cumulative_success", +1))},
                   "d": {"t_T": (("rohe", -1), ("cumulative_success", -1)),
                         "t_R": (("rohe", -1), ("cumulative_success", -1))}}
STAGE_OF = {"n_humans": "n_human", "t_T": "t_T", "t_R": "t_R"}
SCALE_FIELDS = ("n_robots", "n_humans")  # what the scale stage varies, together
SCALE_OPPONENT = "fd"
SCALE_FINALS = ("rohe", "cumulative_success", "cumulative_human_effort")
METRIC_LABELS = {"rohe": "RoHE", "cumulative_success": "cumulative success",
                 EFFORT: "success at equal effort"}


def verdict_of(interval: Interval, direction: int) -> str:
    """'holds' / 'contradicted' / 'inconclusive' for an interval and the paper's sign."""
    low, high = sorted((direction * interval.low, direction * interval.high))
    if low > 0:
        return "holds"
    if high < 0:
        return "contradicted"
    return "inconclusive"


def combine(parts: list[dict[str, Any]]) -> str:
    """A claim's verdict from its parts' verdicts (module docstring)."""
    verdicts = [p["verdict"] for p in parts]
    if "contradicted" in verdicts:
        return "contradicted"
    tested = [v for v in verdicts if v != "not testable"]
    if not tested:
        return "not testable"
    return "holds" if all(v == "holds" for v in tested) else "inconclusive"


def saturation(means: dict[Any, float]) -> dict[str, Any]:
    """Whether one metric is saturated over groups {name: mean over seeds} (module
    docstring): saturated, the lowest and the highest group and their means."""
    present = {k: float(v) for k, v in means.items() if v == v}
    if not present:
        return {"saturated": False, "n_groups": 0}
    low = min(present, key=lambda k: (present[k], str(k)))
    high = max(present, key=lambda k: (present[k], str(k)))
    saturated = len(present) >= 2 and present[low] >= (1.0 - SATURATION) * present[high]
    return {"saturated": bool(saturated), "n_groups": len(present), "lowest": str(low),
            "lowest_mean": present[low], "highest": str(high), "highest_mean": present[high]}


def _saturation_by_network(cells: pd.DataFrame, metric: str) -> dict[tuple[str, str], dict]:
    """(task, network) -> saturation of `metric` over the policies the sweep ran there."""
    out = {}
    for (task, network), g in cells.groupby(["task", "network"], sort=True):
        out[(task, network)] = saturation(g.groupby("policy")[metric].mean().to_dict())
    return out


def _saturation_text(metric: str, infos: dict[str, dict[str, Any]]) -> str:
    """'cumulative success saturated on always (FD 36.50 to ASA 38.00), ...'."""
    def one(info: dict[str, Any]) -> str:
        return (f"{_group(info['lowest'])} {_num(info['lowest_mean'])} to "
                f"{_group(info['highest'])} {_num(info['highest_mean'])}")
    where = "; ".join(f"{name}: {one(info)}" for name, info in infos.items())
    return (f"{METRIC_LABELS[metric]} saturated, every group within {SATURATION:.0%} of the "
            f"best ({where})")


def _group(name: str) -> str:
    return _label(name) if name in POLICIES else name


def _not_testable(part: dict[str, Any], why: str, kind: str = "missing") -> dict[str, Any]:
    return {**part, "verdict": "not testable", "not_testable": kind, "reason": why}


def _judged(part: dict[str, Any], interval: Interval, direction: int,
            groups: dict[Any, np.ndarray]) -> dict[str, Any]:
    counts = [len(v) for v in groups.values()]
    return {**part, "difference": interval.as_dict(), "verdict": verdict_of(interval, direction),
            "n_seeds": {"min": min(counts), "max": max(counts)}}


def _seed_groups(cells: pd.DataFrame, key: str, metric: str) -> dict[Any, np.ndarray]:
    return {k: g.sort_values("seed")[metric].to_numpy(np.float64)
            for k, g in cells.groupby(key, sort=True)}


def _few_seeds(groups: dict[Any, np.ndarray]) -> list[str]:
    return [f"{k}: {len(v)} seed" for k, v in groups.items() if len(v) < MIN_SEEDS]


def _saturated_or_few_seeds(part: dict[str, Any], where: str, info: dict[str, Any],
                            groups: dict[Any, np.ndarray],
                            prefix: str = "") -> dict[str, Any] | None:
    """`part` as not testable when cumulative success is saturated (`info`, on `where`)
    or a group of `groups` has fewer than MIN_SEEDS seeds; None when it can be judged."""
    if info["saturated"]:
        return _not_testable(part, _saturation_text("cumulative_success", {where: info}),
                             "saturated")
    few = _few_seeds(groups)
    if few:
        return _not_testable(part, f"fewer than {MIN_SEEDS} seeds ({prefix}{'; '.join(few)})")
    return None


def _means(groups: dict[Any, np.ndarray]) -> dict[str, dict[str, float]]:
    """Mean and interval per group; policies in the paper's order, values ascending."""
    out = {}
    names = list(groups)
    if all(isinstance(n, str) for n in names):
        names = ordered(names, "policy")
    for name in names:
        values = groups[name]
        interval = bootstrap({"x": values}, lambda m: m["x"])
        out[str(name)] = {**interval.as_dict(), "n_seeds": int(len(values))}
    return out


def _best(means: dict[str, float], among: list[str]) -> str | None:
    """The policy of `among` with the highest mean; ties to the paper's row order."""
    rank = {p: i for i, p in enumerate(POLICIES)}
    present = [p for p in among if p in means and means[p] == means[p]]
    return max(present, key=lambda p: (means[p], -rank.get(p, 99))) if present else None


def _best_minus_best(ours: list[str], baselines: list[str]) -> Callable:
    def statistic(m: dict[str, np.ndarray]) -> np.ndarray:
        return (np.max(np.stack([m[p] for p in ours]), axis=0)
                - np.max(np.stack([m[p] for p in baselines]), axis=0))
    return statistic


def _paper_best(table: pd.DataFrame, task: str, policies: list[str],
                metric: str) -> dict[str, Any] | None:
    """The paper's best-of-ours minus best-baseline `metric` among `policies` for one task."""
    rows = table[(table["task"] == task) & table["policy"].isin(policies)]
    means = dict(zip(rows["policy"], rows[f"{metric}_mean"].astype(float), strict=True))
    best_ours = _best(means, [p for p in OURS if p in means])
    best_base = _best(means, [p for p in means if p not in OURS])
    if best_ours is None or best_base is None:
        return None
    diff = means[best_ours] - means[best_base]
    return {"values": {p: means[p] for p in ordered(means, "policy")}, "best_ours": best_ours,
            "best_baseline": best_base, "difference": diff,
            "ratio": means[best_ours] / means[best_base] if means[best_base] > 0 else None,
            "verdict": "holds" if diff > 0 else "contradicted"}


def _a_part(task: str, metric: str, cells: pd.DataFrame, value: str,
            saturated: dict[tuple[str, str], dict], paper: Callable) -> dict[str, Any]:
    """One part of (a). `cells`: one row per job of `task` (policy, network, seed, `value`)."""
    part: dict[str, Any] = {"task": task, "metric": metric}
    by_policy = cells.groupby("policy")["network"].apply(set)
    common = set.intersection(*by_policy.tolist())
    networks = ordered(common, "network")
    part["networks"] = networks
    dropped = sorted(set(cells["network"]) - common)
    if dropped:
        part["networks_left_out"] = dropped  # not run for every policy
    ours = [p for p in OURS if p in by_policy.index]
    baselines = [p for p in ordered(by_policy.index, "policy") if p not in OURS]
    part["policies"] = ordered(by_policy.index, "policy")
    if not ours or not baselines:
        return _not_testable(part, f"{task} needs ASA or n-ASA and at least one baseline; "
                                   f"the sweep has {', '.join(part['policies'])}")
    if not networks:
        return _not_testable(part, f"no network is run by every policy on {task}")
    part.update(paper(part["policies"], common))
    infos = {n: saturated.get((task, n), {"saturated": False}) for n in networks}
    full = [n for n in networks if infos[n]["saturated"]]
    if full:
        part["networks_saturated"] = full
        part["saturation"] = _saturation_text(
            "cumulative_success" if metric != EFFORT else EFFORT, {n: infos[n] for n in full})
    kept_networks = [n for n in networks if n not in full]
    if not kept_networks:
        return _not_testable(part, part["saturation"], "saturated")
    part["networks"] = kept_networks
    kept = cells[cells["network"].isin(kept_networks)]
    per_seed = kept.groupby(["policy", "seed"]).agg(value=(value, "mean"),
                                                    n=("network", "nunique")).reset_index()
    per_seed = per_seed[per_seed["n"] == len(kept_networks)]  # seeds with every network
    groups = _seed_groups(per_seed, "policy", "value")
    part["means"] = _means(groups)
    point = {p: v["estimate"] for p, v in part["means"].items()}
    part["best_ours"] = _best(point, ours)
    part["best_baseline"] = _best(point, baselines)
    if part["best_ours"] is None or part["best_baseline"] is None:
        return _not_testable(part, f"no seed of {task} has every network")
    best_base = point[part["best_baseline"]]
    part["ratio"] = point[part["best_ours"]] / best_base if best_base > 0 else None
    few = _few_seeds(groups)
    if few:
        return _not_testable(part, f"fewer than {MIN_SEEDS} seeds ({'; '.join(few)})")
    ours = [p for p in ours if p in groups]
    baselines = [p for p in baselines if p in groups]
    return _judged(part, bootstrap(groups, _best_minus_best(ours, baselines)), +1, groups)


def claim_a(main: pd.DataFrame, at_effort: pd.DataFrame | None) -> dict[str, Any]:
    """(a) per task and metric: best of ours minus best baseline, averaged over the networks
    that every policy of the task has. `at_effort`: `seed_success_at_effort` of the main
    variant's jobs (None: no job curves, the equal-effort parts are not testable)."""
    ref1, ref3 = reference_tables()
    success_sat = _saturation_by_network(main, "cumulative_success")
    effort_sat = {} if at_effort is None else _saturation_by_network(at_effort, "success")
    parts = []
    for task in TASKS:
        cells = main[main["task"] == task]
        for metric in A_METRICS:
            if cells.empty:
                parts.append(_not_testable({"task": task, "metric": metric},
                                           f"no {task} jobs in this sweep"))
                continue
            if metric == EFFORT:
                rows = None if at_effort is None else at_effort[
                    (at_effort["task"] == task) & at_effort["network"].isin(set(cells["network"]))]
                if rows is None or rows.empty:
                    why = ("no job curves given" if at_effort is None else
                           f"no {task} job called a human: no effort budget")
                    parts.append(_not_testable({"task": task, "metric": metric}, why))
                    continue
                parts.append(_a_part(task, metric, rows, "success", effort_sat,
                                     lambda policies, common: {}))
                continue

            def paper(policies, common, task=task, metric=metric):
                same = ref3[ref3["network"].isin(common)].groupby(
                    ["policy", "task"], as_index=False)[f"{metric}_mean"].mean()
                return {"paper_table1": _paper_best(ref1, task, policies, metric),
                        "paper_same_networks": _paper_best(same, task, policies, metric)}

            parts.append(_a_part(task, metric, cells, metric, success_sat, paper))
    return _claim("a", parts)


def claim_b(main: pd.DataFrame) -> dict[str, Any]:
    """(b) per task and opponent: ASA minus the opponent's RoHE on changing_scarce."""
    _, ref3 = reference_tables()
    parts = []
    cs = main[main["network"] == "changing_scarce"]
    success_sat = _saturation_by_network(cs, "cumulative_success")
    for task in TASKS:
        paper = ref3[(ref3["network"] == "changing_scarce") & (ref3["task"] == task)]
        paper = dict(zip(paper["policy"], paper["rohe_mean"].astype(float), strict=True))
        for opponent in B_OPPONENTS:
            part: dict[str, Any] = {"task": task, "network": "changing_scarce",
                                    "opponent": opponent}
            if "asa" in paper and opponent in paper:
                diff = paper["asa"] - paper[opponent]
                part["paper_table3"] = {"rohe": {"asa": paper["asa"],
                                                 opponent: paper[opponent]},
                                        "difference": diff,
                                        "verdict": "holds" if diff > 0 else "contradicted"}
            if main[main["task"] == task].empty:
                parts.append(_not_testable(part, f"no {task} jobs in this sweep"))
                continue
            cells = cs[(cs["task"] == task) & cs["policy"].isin(["asa", opponent])]
            have = set(cells["policy"])
            if have != {"asa", opponent}:
                lacking = [_label(p) for p in ("asa", opponent) if p not in have]
                parts.append(_not_testable(part, f"no changing_scarce jobs of "
                                                 f"{', '.join(lacking)} on {task}"))
                continue
            groups = _seed_groups(cells, "policy", "rohe")
            part["means"] = _means(groups)
            info = success_sat.get((task, "changing_scarce"), {"saturated": False})
            blocked = _saturated_or_few_seeds(part, "changing_scarce", info, groups)
            if blocked:
                parts.append(blocked)
                continue
            interval = bootstrap(groups, lambda m, o=opponent: m["asa"] - m[o])
            parts.append(_judged(part, interval, +1, groups))
    return _claim("b", parts)


def ablation_rows(frame: pd.DataFrame, variant: str | None, field: str) -> pd.DataFrame:
    """The jobs that differ from the main variant in `field` alone (the main variant's own
    jobs included)."""
    return _rows_differing_in(frame, variant, (field,))


def _without_learner_keys(fields: dict[str, Any], keys: tuple[str, ...]) -> dict[str, Any]:
    """Variant fields with the learner override keys `keys` left out."""
    overrides = fields.get("overrides")
    if not keys or not isinstance(overrides, dict) or not isinstance(
            overrides.get("learner"), dict):
        return fields
    learner = {k: v for k, v in overrides["learner"].items() if k not in keys}
    rest = {k: v for k, v in overrides.items() if k != "learner"}
    return {**fields, "overrides": {**rest, **({"learner": learner} if learner else {})}}


def _rows_differing_in(frame: pd.DataFrame, variant: str | None, axes: tuple[str, ...],
                       also=lambda fields: True,
                       learner_axes: tuple[str, ...] = ()) -> pd.DataFrame:
    """The jobs whose variant equals the main one outside `axes` (and outside the learner
    override keys `learner_axes`) and whose variant fields pass `also` (the main variant's
    own jobs included when they pass)."""
    if variant is None or frame.empty:
        return frame.iloc[0:0]
    base = _without_learner_keys(json.loads(variant), learner_axes)
    keep = []
    for v in frame["variant"]:
        fields = _without_learner_keys(json.loads(v), learner_axes)
        keep.append(all(fields[k] == base[k] for k in base if k not in axes) and also(fields))
    return frame[np.array(keep, dtype=bool)]


def _ablation_pair(rows: pd.DataFrame, field: str) -> tuple[str, str] | None:
    """(asa, always) when it has two values of `field`, else the pair with the most jobs."""
    counts = rows.groupby(["policy", "network"])[field].nunique()
    pairs = [p for p, n in counts.items() if n >= 2]
    if not pairs:
        return None
    if ("asa", "always") in pairs:
        return ("asa", "always")
    sizes = rows.groupby(["policy", "network"]).size()
    return min(pairs, key=lambda p: (-int(sizes[p]), p))


def scale_rows(frame: pd.DataFrame, variant: str | None) -> pd.DataFrame:
    """The jobs of the scale stage: those that differ from the main variant in n_robots and
    n_humans alone, with n_humans = n_robots / ROBOTS_PER_HUMAN (the main variant's own jobs
    when they keep that ratio), and in the learner keys the stage sizes for the fleet
    (`workers.learner_sizing.FLEET_SIZED_KEYS`, rules.md#learner-fleet-scale); empty unless
    they hold at least two fleet sizes."""
    from pipeline.config.schema import ROBOTS_PER_HUMAN
    from workers.learner_sizing import FLEET_SIZED_KEYS

    rows = _rows_differing_in(
        frame, variant, tuple(SCALE_FIELDS),
        also=lambda f: f["n_robots"] == ROBOTS_PER_HUMAN * f["n_humans"],
        learner_axes=FLEET_SIZED_KEYS)
    return rows if not rows.empty and rows["n_robots"].nunique() >= 2 else frame.iloc[0:0]


def scale_table(rows: pd.DataFrame) -> pd.DataFrame:
    """Per task, network, policy and fleet size (`scale_rows`): n_humans, n_seeds and the
    mean and sample std (ddof = 1) over seeds of the final RoHE, cumulative success and
    cumulative human effort; tasks, networks and policies in the paper's orders, N
    ascending."""
    columns = ["task", "network", "policy", "n_robots", "n_humans", "n_seeds"] + [
        f"{k}_{s}" for k in SCALE_FINALS for s in ("mean", "std")]
    if rows.empty:
        return pd.DataFrame(columns=columns)
    aggs: dict[str, Any] = {"n_seeds": ("seed", "nunique")}
    for k in SCALE_FINALS:
        aggs[f"{k}_mean"] = (k, "mean")
        aggs[f"{k}_std"] = (k, "std")
    out = rows.groupby(["task", "network", "policy", "n_robots", "n_humans"], sort=True).agg(
        **aggs).reset_index()
    rank = {axis: {v: i for i, v in enumerate(ordered(out[axis], axis))}
            for axis in ("task", "network", "policy")}
    out = out.assign(**{f"_{a}": out[a].map(r) for a, r in rank.items()})
    out = out.sort_values(["_task", "_network", "_policy", "n_robots"], kind="stable")
    return out[columns].reset_index(drop=True)


def claim_scale(rows: pd.DataFrame) -> dict[str, Any]:
    """(e) per task, network and fleet size N: ASA minus FD in RoHE (`scale_rows`)."""
    _, ref3 = reference_tables()
    parts = []
    for task in ordered(rows["task"], "task"):
        for network in ordered(rows.loc[rows["task"] == task, "network"], "network"):
            here = rows[(rows["task"] == task) & (rows["network"] == network)]
            for n in sorted(set(here["n_robots"])):
                cells = here[here["n_robots"] == n]
                part: dict[str, Any] = {"task": task, "network": network,
                                        "n_robots": int(n),
                                        "n_humans": int(cells["n_humans"].iloc[0]),
                                        "opponent": SCALE_OPPONENT}
                paper = ref3[(ref3["network"] == network) & (ref3["task"] == task)]
                paper = dict(zip(paper["policy"], paper["rohe_mean"].astype(float),
                                 strict=True))
                if n == 100 and "asa" in paper and SCALE_OPPONENT in paper:
                    diff = paper["asa"] - paper[SCALE_OPPONENT]
                    part["paper_table3"] = {
                        "rohe": {"asa": paper["asa"], SCALE_OPPONENT: paper[SCALE_OPPONENT]},
                        "difference": diff, "verdict": "holds" if diff > 0 else "contradicted"}
                pair = cells[cells["policy"].isin(["asa", SCALE_OPPONENT])]
                have = set(pair["policy"])
                if have != {"asa", SCALE_OPPONENT}:
                    lacking = [_label(p) for p in ("asa", SCALE_OPPONENT) if p not in have]
                    parts.append(_not_testable(part, f"no {', '.join(lacking)} jobs at N = {n}"))
                    continue
                groups = _seed_groups(pair, "policy", "rohe")
                part["means"] = _means(groups)
                info = saturation(pair.groupby("policy")["cumulative_success"].mean().to_dict())
                blocked = _saturated_or_few_seeds(part, f"{network}, N = {n}", info, groups)
                if blocked:
                    parts.append(blocked)
                    continue
                interval = bootstrap(groups, lambda m: m["asa"] - m[SCALE_OPPONENT])
                parts.append(_judged(part, interval, +1, groups))
    return _claim("e", parts)


def claim_ablation(claim_id: str, frame: pd.DataFrame, variant: str | None) -> dict[str, Any]:
    """(c) or (d): per field, task and metric, the slope per doubling of the field."""
    parts = []
    for field, metrics in ABLATION_CLAIMS[claim_id].items():
        rows = ablation_rows(frame, variant, field)
        pair = _ablation_pair(rows, field)
        for task in TASKS:
            for metric, sign in metrics:
                part: dict[str, Any] = {"field": field, "task": task, "metric": metric,
                                        "paper_direction": "rises" if sign > 0 else "falls"}
                if pair is None:
                    parts.append(_not_testable(part, f"no {field} ablation (run `fleetpipe "
                                                     f"sweep configs/ablations.yaml --stage "
                                                     f"{STAGE_OF[field]}`)"))
                    continue
                part["policy"], part["network"] = pair
                if pair != ("asa", "always"):
                    part["note"] = (f"the paper's ablation is ASA on always; this sweep's is "
                                    f"{_label(pair[0])} on {pair[1]}")
                cells = rows[(rows["policy"] == pair[0]) & (rows["network"] == pair[1])
                             & (rows["task"] == task)]
                values = sorted(set(cells[field]))
                part["values"] = [int(v) for v in values]
                if not values:
                    parts.append(_not_testable(part, f"no {task} jobs in the {field} ablation"))
                    continue
                if len(values) < 2:
                    parts.append(_not_testable(part, f"one value of {field} on {task} "
                                                     "(needs two)"))
                    continue
                groups = _seed_groups(cells, field, metric)
                part["means"] = {str(k): v for k, v in _means(groups).items()}
                info = saturation({f"{field} = {k}": float(np.mean(v)) for k, v in
                                   _seed_groups(cells, field, "cumulative_success").items()})
                blocked = _saturated_or_few_seeds(part, f"{_label(pair[0])} on {pair[1]}",
                                                  info, groups, f"{field} = ")
                if blocked:
                    parts.append(blocked)
                    continue
                if min(values) <= 0:
                    parts.append(_not_testable(part, f"{field} values must be positive for a "
                                                     "slope per doubling"))
                    continue
                slope = log2_slope(np.array(values, dtype=np.float64))
                keys = sorted(groups)
                interval = bootstrap({str(k): groups[k] for k in keys},
                                     lambda m, keys=keys, slope=slope: slope(
                                         np.stack([m[str(k)] for k in keys], axis=-1)))
                parts.append(_judged(part, interval, sign, groups))
    return _claim(claim_id, parts)


def _claim(claim_id: str, parts: list[dict[str, Any]]) -> dict[str, Any]:
    judged = [p for p in parts if "n_seeds" in p]
    counts = {"min": min(p["n_seeds"]["min"] for p in judged),
              "max": max(p["n_seeds"]["max"] for p in judged)} if judged else None
    return {"id": claim_id, "statement": STATEMENTS[claim_id], "verdict": combine(parts),
            "paper_source": PAPER_SOURCES[claim_id],
            "counts": {v: sum(p["verdict"] == v for p in parts) for v in VERDICTS},
            "n_seeds": counts, "seeds": _seeds_text(counts),
            "tested": [_part_name(p) for p in parts if p["verdict"] != "not testable"],
            "not_tested": [f"{_part_name(p)}: {p['reason']}" for p in parts
                           if p["verdict"] == "not testable"],
            "parts": parts}


def _seeds_text(counts: dict[str, int] | None) -> str:
    """'rests on 3 seeds per group' (a group: a policy, or an ablation value)."""
    if counts is None:
        return "rests on no tested part"
    n = (str(counts["min"]) if counts["min"] == counts["max"]
         else f"{counts['min']} to {counts['max']}")
    weak = " (see the note on few seeds)" if counts["min"] < 5 else ""
    return f"rests on {n} seeds per group{weak}"


def _part_name(part: dict[str, Any]) -> str:
    name = part["task"]
    if "n_robots" in part:
        return (f"{name} / {part['network']} / N = {part['n_robots']} / ASA vs "
                f"{_label(part['opponent'])}")
    if "field" in part:
        return f"{part['field']} / {name} / {part['metric']}"
    if "opponent" in part:
        return f"{name} / ASA vs {_label(part['opponent'])}"
    if "metric" in part:
        return f"{name} / {part['metric']}"
    return name


def evaluate_claims(frame: pd.DataFrame, variant: str | None,
                    jobs: list[Any] | None = None) -> dict[str, Any]:
    """Every claim on a sweep's jobs. `frame`: one row per finished job, as
    `pipeline.read.aggregate.results_frame` builds it (task, network, policy, seed, variant,
    the variant fields, rohe, cumulative_success); `variant`: the main variant (Tables 1
    and 3); `jobs`: the main variant's jobs with their curves (`JobResult`; None: the
    equal-effort parts are not testable). Returns {claims: [dicts, ids a-d, then e when
    the sweep holds the scale stage (`scale_rows`)], scope, rule}."""
    main = frame[frame["variant"] == variant] if variant is not None else frame.iloc[0:0]
    at_effort = seed_success_at_effort(jobs) if jobs is not None else None
    claims = [claim_a(main, at_effort), claim_b(main), claim_ablation("c", frame, variant),
              claim_ablation("d", frame, variant)]
    scale = scale_rows(frame, variant)
    if not scale.empty:
        claims.append(claim_scale(scale))
    return {"claims": claims, "scope": scope(main) if len(main) else None,
            "rule": {"confidence": CONFIDENCE, "resamples": N_RESAMPLES, "seed": SEED,
                     "min_seeds": MIN_SEEDS, "saturation": SATURATION, "verdicts": VERDICTS,
                     "text": RULE_TEXT, "seeds_note": SEEDS_NOTE}}


RULE_TEXT = (
    "Each part is a difference (or, for ablations, a slope per doubling of the varied "
    "setting) with a 95% percentile-bootstrap interval over seeds (10,000 resamples, "
    f"generator seed {SEED}; each policy's or value's seeds resampled independently). "
    "'holds': the interval lies strictly on the paper's side of 0. 'contradicted': strictly "
    "on the other side. 'inconclusive': it contains 0 (touching counts). 'not testable': the "
    "sweep lacks the task, network, policy, ablation, job curves or a second seed (fewer than "
    f"{MIN_SEEDS} seeds give no interval), or the metric is saturated. Saturated: on a task "
    "and network, every policy's mean over seeds (for an ablation, every value's) within "
    f"{SATURATION:.0%} of the best (lowest >= {1 - SATURATION:g} x highest, at least two "
    "groups; no success at all counts). RoHE and cumulative-success parts leave out the "
    "networks where cumulative success is saturated (there RoHE ranks policies by human "
    "effort alone), the equal-effort part those where success within the budget is; a part "
    "left with no network is not testable (saturated). Claim (a) compares the best of ASA "
    "and n-ASA with the best baseline in RoHE, in cumulative success and in success within "
    "the smallest final effort of the task x network (tables/effort_matched.md, last budget). "
    "Claim (e), in a sweep with the scale stage, compares ASA with FD in RoHE per network "
    "and fleet size N, leaving out those where their cumulative success is saturated. "
    "A claim is contradicted when any part is; else it holds when every testable part holds, "
    "is inconclusive when some testable part is, and is not testable when no part is.")

SEEDS_NOTE = (
    "What a few seeds can show. The interval is a percentile bootstrap over seeds: with n "
    "seeds a policy's resampled mean takes at most C(2n-1, n) values (2 seeds: 3; 3 seeds: "
    "10), and its 95% interval is the range of its seeds (each extreme is drawn with "
    "probability 1/n^n, above 2.5% for n <= 3). The range of 3 seeds covers the true mean of "
    "a symmetric distribution 75% of the time (2 seeds: 50%); for a difference of two "
    "policies with 3 seeds each, about 81% (simulated, normal seeds). So no interval here "
    "reaches its nominal 95% coverage with fewer than about 10 seeds. A 'holds' or "
    "'contradicted' on 3 seeds is weak evidence: the seeds agree, not more. An "
    "'inconclusive' is not evidence against the claim: it says the seeds spread too much "
    "for this test, and more seeds may decide it.")


# --- rendering -----------------------------------------------------------------------------

def _num(x: float | None, digits: int = 2) -> str:
    return "-" if x is None or x != x else f"{x:.{digits}f}"


def _ci(d: dict[str, float] | None) -> str:
    if not d:
        return "-"
    return f"{_num(d['estimate'])} [{_num(d['low'])}, {_num(d['high'])}]"


def _ours_text(part: dict[str, Any]) -> str:
    means = part.get("means") or {}
    if "field" in part:
        return ", ".join(f"{k}: {_num(v['estimate'])}" for k, v in means.items()) or "-"
    return ", ".join(f"{_label(p)} {_num(v['estimate'])}" for p, v in means.items()) or "-"


def _paper_text(part: dict[str, Any], claim_id: str) -> str:
    if claim_id == "a":
        texts = []
        for key, label in (("paper_table1", "Table 1"), ("paper_same_networks",
                                                          "Table 3 over our networks")):
            p = part.get(key)
            if p:
                texts.append(f"{label}: {_label(p['best_ours'])} "
                             f"{_num(p['values'][p['best_ours']])} vs "
                             f"{_label(p['best_baseline'])} "
                             f"{_num(p['values'][p['best_baseline']])}"
                             + (f" = {_num(p['ratio'])}x" if p["ratio"] is not None else "")
                             + f" ({p['verdict']})")
        return "; ".join(texts) or "-"
    if claim_id in ("b", "e"):
        p = part.get("paper_table3")
        if not p:
            return "-" if claim_id == "b" else "- (paper: N = 100 alone)"
        return (f"ASA {_num(p['rohe']['asa'])} vs {_label(part['opponent'])} "
                f"{_num(p['rohe'][part['opponent']])} ({p['verdict']})")
    return part["paper_direction"]


def _row_name(part: dict[str, Any], claim_id: str) -> str:
    if "field" in part:
        name = f"{part['field']} / {_label(part['task'])} / {METRIC_LABELS[part['metric']]}"
    elif claim_id == "b":
        name = f"{_label(part['task'])}: ASA vs {_label(part['opponent'])}"
    elif claim_id == "e":
        name = (f"{_label(part['task'])} / {_label(part['network'])} / N = "
                f"{part['n_robots']:,} (H = {part['n_humans']:,}): ASA vs "
                f"{_label(part['opponent'])}")
    else:
        name = (f"{_label(part['task'])} / {METRIC_LABELS[part['metric']]} "
                f"({', '.join(part['networks'])}; best: {_label(part['best_ours'])} vs "
                f"{_label(part['best_baseline'])})")
        if part.get("networks_saturated"):
            name += f" (left out, saturated: {part['saturation']})"
    if "note" in part:
        name += f" ({part['note']})"
    return name


def claims_markdown(result: dict[str, Any], sweep_name: str) -> str:
    """tables/claims.md: the rule, the scope, the note on seeds, then one section per claim."""
    lines = [f"# The paper's claims on {sweep_name}", ""]
    sc = result["scope"]
    lines += [f"Scope: {sc['line'] if sc else 'no finished jobs of the main variant'}.", "",
              f"Rule: {result['rule']['text']}", "", f"Seeds: {result['rule']['seeds_note']}",
              ""]
    head = ["Claim", "Verdict", *[v.capitalize() for v in VERDICTS], "Seeds"]
    lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for c in result["claims"]:
        seeds = "-" if c["n_seeds"] is None else (
            str(c["n_seeds"]["min"]) if c["n_seeds"]["min"] == c["n_seeds"]["max"]
            else f"{c['n_seeds']['min']}-{c['n_seeds']['max']}")
        lines.append(f"| ({c['id']}) {c['statement']} | **{c['verdict']}** | "
                     + " | ".join(str(c["counts"][v]) for v in VERDICTS) + f" | {seeds} |")
    for c in result["claims"]:
        lines += ["", f"## ({c['id']}) {c['statement']}", "",
                  f"Verdict: **{c['verdict']}**; {c['seeds']}. Paper: {c['paper_source']}.", ""]
        tested = [p for p in c["parts"] if p["verdict"] != "not testable"]
        if tested:
            if c["id"] in ("a", "b", "e"):
                head = ["Part", "Ours: mean per policy", "Difference [95% CI]", "Seeds",
                        "Paper", "Verdict"]
            else:
                head = ["Field / task / metric", "Ours: mean per value",
                        "Slope per doubling [95% CI]", "Seeds", "Paper", "Verdict"]
            lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
            for p in tested:
                diff = _ci(p.get("difference"))
                if p.get("ratio") is not None:
                    diff += f"; ratio {_num(p['ratio'])}x"
                n = p["n_seeds"]
                seeds = str(n["min"]) if n["min"] == n["max"] else f"{n['min']}-{n['max']}"
                lines.append(f"| {_row_name(p, c['id'])} | {_ours_text(p)} | {diff} | {seeds} | "
                             f"{_paper_text(p, c['id'])} | **{p['verdict']}** |")
        untested = [p for p in c["parts"] if p["verdict"] == "not testable"]
        if untested:
            lines += ([] if lines[-1] == "" else [""]) + ["Not testable from this sweep:", ""]
            by_reason: dict[str, list[str]] = {}
            for p in untested:
                by_reason.setdefault(p["reason"], []).append(_part_name(p))
            lines += [f"- {', '.join(names)}: {why}" for why, names in by_reason.items()]
    return "\n".join(lines) + "\n"


def claims_json(result: dict[str, Any]) -> list[dict[str, Any]]:
    """tables/claims.json: a list of {id, statement, verdict, ...numbers}, ids a-d (and e
    with the scale stage); the scope and rule ride on each claim so that one object reads
    alone."""
    return [{**c, "scope": result["scope"]["line"] if result["scope"] else None,
             "rule": result["rule"]} for c in result["claims"]]


def claims_outputs(frame: pd.DataFrame, variant: str | None, sweep_name: str,
                   jobs: list[Any] | None = None) -> dict[str, str]:
    """{file name: text} of the claims report (tables/claims.md and claims.json); `jobs`:
    the main variant's jobs (for claim (a) at equal effort)."""
    result = evaluate_claims(frame, variant, jobs)
    return {"claims.md": claims_markdown(result, sweep_name),
            "claims.json": json.dumps(_json_ready(claims_json(result)), indent=2,
                                      sort_keys=True, allow_nan=False) + "\n"}


def _json_ready(obj: Any) -> Any:
    """NaN/inf -> None and numpy scalars -> Python, recursively (strict JSON)."""
    if isinstance(obj, dict):
        return {str(k): _json_ready(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_json_ready(v) for v in obj]
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, float) and not np.isfinite(obj):
        return None
    return obj
