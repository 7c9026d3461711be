"""The paper's four claims, tested on a sweep's data (written by `fleetpipe aggregate` as
tables/claims.md and tables/claims.json).

(a) ASA or n-ASA has the best RoHE on each task, averaged over networks (Table 1).
(b) ASA beats n-ASA on changing_scarce (section 5, "time-varying connection probabilities").
(c) With more humans RoHE falls and cumulative success rises (A.6, Figure 11).
(d) Larger t_T and t_R hurt: RoHE and cumulative success fall (A.6, Figures 12 and 13).

The rule. Each claim splits into parts (a task; for (c) and (d) also a metric and a
field). A part is a difference in the paper's direction with a 95% seed-level interval
(`pipeline.read.intervals.bootstrap`: seeds resampled with a fixed generator seed):
- (a) best of {ASA, n-ASA} minus best baseline, RoHE per seed averaged over the networks
  every policy of the task has (Table 1's procedure on a common set of networks);
- (b) ASA minus n-ASA, RoHE on changing_scarce;
- (c), (d) the least-squares slope of the per-value mean against log2(value) (the change
  per doubling of n_humans, t_T or t_R), for ASA on `always` when the sweep has it (the
  paper's ablation), else the policy/network pair with the most ablation jobs (flagged).
Evidence of a part: "shown" when the interval lies strictly on the paper's side of 0,
"contradicted" when strictly on the other side, "inconclusive" when it contains 0 (an
interval touching 0 contains it), "missing" when the sweep lacks what the part needs (a
task, a network, a policy, an ablation field, or a second seed: one seed gives no
interval). Verdict of a part: shown -> "holds", contradicted or inconclusive -> "does not
hold" (a claim this sweep cannot show is not supported by it; `evidence` tells a
contradiction from too few seeds), missing -> "not testable". Verdict of a claim: over its
testable parts, "holds" when every one holds, else "does not hold"; "not testable" when
none is testable. The parts the sweep could not test are listed with what is missing.
The paper's side: the same statistic on the paper's tables (Table 1 for (a), both as
published and as the mean of Table 3 over our networks; Table 3 for (b)); (c) and (d)
quote the appendix (the figures are not transcribed).
"""

from __future__ import annotations

import json
from collections.abc import Callable
from typing import Any

import numpy as np
import pandas as pd

from pipeline.read.intervals import CONFIDENCE, N_RESAMPLES, SEED, Interval, bootstrap, log2_slope
from pipeline.read.labels import label as _label
from pipeline.read.labels import ordered
from pipeline.read.results import OURS, POLICIES, TASKS, reference_tables
from pipeline.read.scope import scope

MIN_SEEDS = 2
VERDICTS = ("holds", "does not hold", "not testable")
VERDICT_OF = {"shown": "holds", "contradicted": "does not hold",
              "inconclusive": "does not hold", "missing": "not testable"}
STATEMENTS = {
    "a": "ASA or n-ASA has the best RoHE on each task, averaged over networks.",
    "b": "ASA beats n-ASA (RoHE) on the changing_scarce network.",
    "c": "With more humans, RoHE falls and cumulative success rises (ASA, always).",
    "d": "Larger t_T and larger t_R hurt: RoHE and cumulative success fall (ASA, always).",
}
PAPER_SOURCES = {
    "a": "Table 1; section 5: 'our ASA and n-ASA policies outperform other baselines in all "
         "environments'",
    "b": "Section 5 and Fig. 3 row 5: 'the ASA policy consistently outperforms n-ASA, n-FD, "
         "and FD' on Changing-Scarce (numbers: Table 3)",
    "c": "A.6, Fig. 11: 'despite the cumulative success values rising with more supervisors, "
         "the RoHE values tend to decrease'",
    "d": "A.6, Figs. 12-13: long t_T 'results in lower RoHE and cumulative success values'; "
         "'as the hard reset time increases, the fleet performance decreases'",
}
# Ablation claims: field -> [(metric, the paper's sign of the slope)].
ABLATION_CLAIMS = {"c": {"n_humans": (("rohe", -1), ("cumulative_success", +1))},
                   "d": {"t_T": (("rohe", -1), ("cumulative_success", -1)),
                         "t_R": (("rohe", -1), ("cumulative_success", -1))}}
STAGE_OF = {"n_humans": "n_human", "t_T": "t_T", "t_R": "t_R"}
METRIC_LABELS = {"rohe": "RoHE", "cumulative_success": "cumulative success"}


def evidence_of(interval: Interval, direction: int) -> str:
    """'shown' / 'contradicted' / 'inconclusive' for an interval and the paper's sign."""
    low, high = sorted((direction * interval.low, direction * interval.high))
    if low > 0:
        return "shown"
    if high < 0:
        return "contradicted"
    return "inconclusive"


def combine(parts: list[dict[str, Any]]) -> str:
    """A claim's verdict from its parts' verdicts (module docstring)."""
    tested = [p["verdict"] for p in parts if p["verdict"] != "not testable"]
    if not tested:
        return "not testable"
    return "holds" if all(v == "holds" for v in tested) else "does not hold"


def _missing(part: dict[str, Any], why: str) -> dict[str, Any]:
    return {**part, "evidence": "missing", "verdict": "not testable", "missing": why}


def _judged(part: dict[str, Any], interval: Interval, direction: int) -> dict[str, Any]:
    evidence = evidence_of(interval, direction)
    return {**part, "difference": interval.as_dict(), "evidence": evidence,
            "verdict": VERDICT_OF[evidence]}


def _seed_groups(cells: pd.DataFrame, key: str, metric: str) -> dict[Any, np.ndarray]:
    return {k: g.sort_values("seed")[metric].to_numpy(np.float64)
            for k, g in cells.groupby(key, sort=True)}


def _few_seeds(groups: dict[Any, np.ndarray]) -> list[str]:
    return [f"{k}: {len(v)} seed" for k, v in groups.items() if len(v) < MIN_SEEDS]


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


def _paper_best(table: pd.DataFrame, task: str, policies: list[str]) -> dict[str, Any] | None:
    """The paper's best-of-ours minus best-baseline RoHE among `policies` for one task."""
    rows = table[(table["task"] == task) & table["policy"].isin(policies)]
    means = dict(zip(rows["policy"], rows["rohe_mean"].astype(float), strict=True))
    best_ours = _best(means, [p for p in OURS if p in means])
    best_base = _best(means, [p for p in means if p not in OURS])
    if best_ours is None or best_base is None:
        return None
    diff = means[best_ours] - means[best_base]
    return {"rohe": {p: means[p] for p in ordered(means, "policy")}, "best_ours": best_ours,
            "best_baseline": best_base, "difference": diff,
            "ratio": means[best_ours] / means[best_base] if means[best_base] > 0 else None,
            "verdict": "holds" if diff > 0 else "does not hold"}


def claim_a(main: pd.DataFrame) -> dict[str, Any]:
    """(a) per task: best of ours minus best baseline, RoHE averaged over the networks that
    every policy of the task has."""
    ref1, ref3 = reference_tables()
    parts = []
    for task in TASKS:
        part: dict[str, Any] = {"task": task}
        cells = main[main["task"] == task]
        if cells.empty:
            parts.append(_missing(part, f"no {task} jobs in this sweep"))
            continue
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
            parts.append(_missing(part, f"{task} needs ASA or n-ASA and at least one baseline; "
                                        f"the sweep has {', '.join(part['policies'])}"))
            continue
        if not networks:
            parts.append(_missing(part, f"no network is run by every policy on {task}"))
            continue
        kept = cells[cells["network"].isin(common)]
        per_seed = kept.groupby(["policy", "seed"]).agg(rohe=("rohe", "mean"),
                                                        n=("network", "nunique")).reset_index()
        per_seed = per_seed[per_seed["n"] == len(common)]  # seeds with every common network
        groups = _seed_groups(per_seed, "policy", "rohe")
        part["rohe"] = _means(groups)
        point = {p: v["estimate"] for p, v in part["rohe"].items()}
        part["best_ours"] = _best(point, ours)
        part["best_baseline"] = _best(point, baselines)
        best_base = point[part["best_baseline"]]
        part["ratio"] = point[part["best_ours"]] / best_base if best_base > 0 else None
        part["paper_table1"] = _paper_best(ref1, task, part["policies"])
        same = ref3[ref3["network"].isin(common)].groupby(["policy", "task"], as_index=False)[
            "rohe_mean"].mean()
        part["paper_same_networks"] = _paper_best(same, task, part["policies"])
        few = _few_seeds(groups)
        if few:
            parts.append(_missing(part, f"fewer than {MIN_SEEDS} seeds ({'; '.join(few)})"))
            continue
        interval = bootstrap({p: v for p, v in groups.items()}, _best_minus_best(ours, baselines))
        parts.append(_judged(part, interval, +1))
    return _claim("a", parts)


def claim_b(main: pd.DataFrame) -> dict[str, Any]:
    """(b) per task: ASA minus n-ASA RoHE on changing_scarce."""
    _, ref3 = reference_tables()
    parts = []
    cs = main[main["network"] == "changing_scarce"]
    for task in TASKS:
        part: dict[str, Any] = {"task": task, "network": "changing_scarce"}
        paper = ref3[(ref3["network"] == "changing_scarce") & (ref3["task"] == task)]
        paper = dict(zip(paper["policy"], paper["rohe_mean"].astype(float), strict=True))
        if "asa" in paper and "n_asa" in paper:
            diff = paper["asa"] - paper["n_asa"]
            part["paper_table3"] = {"rohe": {"asa": paper["asa"], "n_asa": paper["n_asa"]},
                                    "difference": diff,
                                    "verdict": "holds" if diff > 0 else "does not hold"}
        if main[main["task"] == task].empty:
            parts.append(_missing(part, f"no {task} jobs in this sweep"))
            continue
        cells = cs[(cs["task"] == task) & cs["policy"].isin(["asa", "n_asa"])]
        have = set(cells["policy"])
        if have != {"asa", "n_asa"}:
            lacking = [_label(p) for p in ("asa", "n_asa") if p not in have]
            parts.append(_missing(part, f"no changing_scarce jobs of {', '.join(lacking)} "
                                        f"on {task}"))
            continue
        groups = _seed_groups(cells, "policy", "rohe")
        part["rohe"] = _means(groups)
        few = _few_seeds(groups)
        if few:
            parts.append(_missing(part, f"fewer than {MIN_SEEDS} seeds ({'; '.join(few)})"))
            continue
        parts.append(_judged(part, bootstrap(groups, lambda m: m["asa"] - m["n_asa"]), +1))
    return _claim("b", parts)


def ablation_rows(frame: pd.DataFrame, variant: str | None, field: str) -> pd.DataFrame:
    """The jobs that differ from the main variant in `field` alone (the main variant's own
    jobs included)."""
    if variant is None or frame.empty:
        return frame.iloc[0:0]
    base = json.loads(variant)
    keep = []
    for v in frame["variant"]:
        fields = json.loads(v)
        keep.append(all(fields[k] == base[k] for k in base if k != field))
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
                    parts.append(_missing(part, f"no {field} ablation (run `fleetpipe sweep "
                                                f"configs/ablations.yaml --stage "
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
                    parts.append(_missing(part, f"no {task} jobs in the {field} ablation"))
                    continue
                if len(values) < 2:
                    parts.append(_missing(part, f"one value of {field} on {task} (needs two)"))
                    continue
                groups = _seed_groups(cells, field, metric)
                part["means"] = {str(k): v for k, v in _means(groups).items()}
                few = _few_seeds(groups)
                if few:
                    parts.append(_missing(part, f"fewer than {MIN_SEEDS} seeds "
                                                f"({field} = {'; '.join(few)})"))
                    continue
                if min(values) <= 0:
                    parts.append(_missing(part, f"{field} values must be positive for a slope "
                                                "per doubling"))
                    continue
                slope = log2_slope(np.array(values, dtype=np.float64))
                keys = sorted(groups)
                interval = bootstrap({str(k): groups[k] for k in keys},
                                     lambda m, keys=keys, slope=slope: slope(
                                         np.stack([m[str(k)] for k in keys], axis=-1)))
                parts.append(_judged(part, interval, sign))
    return _claim(claim_id, parts)


def _claim(claim_id: str, parts: list[dict[str, Any]]) -> dict[str, Any]:
    return {"id": claim_id, "statement": STATEMENTS[claim_id], "verdict": combine(parts),
            "paper_source": PAPER_SOURCES[claim_id],
            "tested": [_part_name(p) for p in parts if p["verdict"] != "not testable"],
            "not_tested": [f"{_part_name(p)}: {p['missing']}" for p in parts
                           if p["verdict"] == "not testable"],
            "parts": parts}


def _part_name(part: dict[str, Any]) -> str:
    name = part["task"]
    if "field" in part:
        name = f"{part['field']} / {name} / {part['metric']}"
    return name


def evaluate_claims(frame: pd.DataFrame, variant: str | None) -> dict[str, Any]:
    """Every claim on a sweep's jobs. `frame`: one row per finished job, as
    `pipeline.read.aggregate.results_frame` builds it (task, network, policy, seed, variant,
    the variant fields, rohe, cumulative_success); `variant`: the main variant (Tables 1
    and 3). Returns {claims: [4 dicts, ids a-d], scope: {...}, rule: {...}}."""
    main = frame[frame["variant"] == variant] if variant is not None else frame.iloc[0:0]
    claims = [claim_a(main), claim_b(main), claim_ablation("c", frame, variant),
              claim_ablation("d", frame, variant)]
    return {"claims": claims, "scope": scope(main) if len(main) else None,
            "rule": {"confidence": CONFIDENCE, "resamples": N_RESAMPLES, "seed": SEED,
                     "min_seeds": MIN_SEEDS, "text": RULE_TEXT}}


RULE_TEXT = (
    "Each part is a difference (or, for ablations, a slope per doubling of the varied "
    "setting) with a 95% percentile-bootstrap interval over seeds (10,000 resamples, "
    f"generator seed {SEED}; each policy's or value's seeds resampled independently). "
    "'holds': the interval lies strictly on the paper's side of 0. 'does not hold': it lies "
    "on the other side (evidence 'contradicted') or contains 0 (evidence 'inconclusive': "
    "this sweep does not show the claim; more seeds may). 'not testable': the sweep lacks "
    f"the task, network, policy, ablation or a second seed (fewer than {MIN_SEEDS} seeds "
    "give no interval). A claim holds when every tested part holds, does not hold when any "
    "tested part does not, and is not testable when no part is. With few seeds the "
    "bootstrap interval is narrow (2 seeds: the interval of a mean is their range).")


# --- rendering -----------------------------------------------------------------------------

def _num(x: float | None, digits: int = 2) -> str:
    return "-" if x is None or x != x else f"{x:.{digits}f}"


def _ci(d: dict[str, float] | None) -> str:
    if not d:
        return "-"
    return f"{_num(d['estimate'])} [{_num(d['low'])}, {_num(d['high'])}]"


def _ours_text(part: dict[str, Any]) -> str:
    if "field" in part:
        means = part.get("means") or {}
        values = ", ".join(f"{k}: {_num(v['estimate'])}" for k, v in means.items())
        return values or "-"
    rohe = part.get("rohe") or {}
    return ", ".join(f"{_label(p)} {_num(v['estimate'])}" for p, v in rohe.items()) or "-"


def _paper_text(part: dict[str, Any], claim_id: str) -> str:
    if claim_id == "a":
        texts = []
        for key, label in (("paper_table1", "Table 1"), ("paper_same_networks",
                                                          "Table 3 over our networks")):
            p = part.get(key)
            if p:
                texts.append(f"{label}: {_label(p['best_ours'])} {_num(p['rohe'][p['best_ours']])}"
                             f" vs {_label(p['best_baseline'])} "
                             f"{_num(p['rohe'][p['best_baseline']])}"
                             + (f" = {_num(p['ratio'])}x" if p["ratio"] is not None else "")
                             + f" ({p['verdict']})")
        return "; ".join(texts) or "-"
    if claim_id == "b":
        p = part.get("paper_table3")
        return (f"ASA {_num(p['rohe']['asa'])} vs n-ASA {_num(p['rohe']['n_asa'])} "
                f"({p['verdict']})") if p else "-"
    return part["paper_direction"]


def claims_markdown(result: dict[str, Any], sweep_name: str) -> str:
    """tables/claims.md: the rule, the scope, then one section per claim."""
    lines = [f"# The paper's claims on {sweep_name}", ""]
    sc = result["scope"]
    lines += [f"Scope: {sc['line'] if sc else 'no finished jobs of the main variant'}.", "",
              f"Rule: {result['rule']['text']}", ""]
    lines += ["| Claim | Verdict | Tested | Not testable |", "|---|---|---|---|"]
    for c in result["claims"]:
        lines.append(f"| ({c['id']}) {c['statement']} | **{c['verdict']}** | "
                     f"{len(c['tested'])} part(s) | {len(c['not_tested'])} part(s) |")
    for c in result["claims"]:
        lines += ["", f"## ({c['id']}) {c['statement']}", "",
                  f"Verdict: **{c['verdict']}**. Paper: {c['paper_source']}.", ""]
        tested = [p for p in c["parts"] if p["verdict"] != "not testable"]
        if tested:
            if c["id"] in ("a", "b"):
                head = ["Task", "Ours: RoHE per policy", "Difference [95% CI]", "Paper",
                        "Evidence", "Verdict"]
            else:
                head = ["Field / task / metric", "Ours: mean per value",
                        "Slope per doubling [95% CI]", "Paper", "Evidence", "Verdict"]
            lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
            for p in tested:
                name = _label(p["task"]) if "field" not in p else (
                    f"{p['field']} / {_label(p['task'])} / {METRIC_LABELS[p['metric']]}")
                if c["id"] == "a":
                    name += f" ({', '.join(p['networks'])}; best: {_label(p['best_ours'])} " \
                            f"vs {_label(p['best_baseline'])})"
                if "note" in p:
                    name += f" ({p['note']})"
                diff = _ci(p.get("difference"))
                if p.get("ratio") is not None:
                    diff += f"; ratio {_num(p['ratio'])}x"
                lines.append(f"| {name} | {_ours_text(p)} | {diff} | "
                             f"{_paper_text(p, c['id'])} | {p['evidence']} | {p['verdict']} |")
        untested = [p for p in c["parts"] if p["verdict"] == "not testable"]
        if untested:
            lines += ["", "Not testable from this sweep:", ""]
            by_reason: dict[str, list[str]] = {}
            for p in untested:
                by_reason.setdefault(p["missing"], []).append(_part_name(p))
            lines += [f"- {', '.join(names)}: {why}" for why, names in by_reason.items()]
    return "\n".join(lines) + "\n"


def claims_json(result: dict[str, Any]) -> list[dict[str, Any]]:
    """tables/claims.json: a list of {id, statement, verdict, ...numbers}, ids a-d; the
    scope and rule ride on each claim so that one object reads alone."""
    return [{**c, "scope": result["scope"]["line"] if result["scope"] else None,
             "rule": result["rule"]} for c in result["claims"]]


def claims_outputs(frame: pd.DataFrame, variant: str | None, sweep_name: str) -> dict[str, str]:
    """{file name: text} of the claims report (tables/claims.md and claims.json)."""
    result = evaluate_claims(frame, variant)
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
