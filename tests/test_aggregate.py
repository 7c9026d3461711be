"""Aggregation: tables equal an independent recomputation from the Parquet files, partial
sweeps say what is missing, figures are written and the whole stage is deterministic."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from synthetic_sweep import make_spec, make_sweep, write_job
from typer.testing import CliRunner

from pipeline.read import aggregate
from pipeline.read.aggregate import aggregate_sweep


def _by_hand(sweep: Path) -> pd.DataFrame:
    """Final values straight from every job's files: pandas only, no pipeline code."""
    rows = []
    for summary_path in sorted(sweep.glob("jobs/*/summary.json")):
        spec = json.loads(summary_path.read_text())["spec"]
        ts = pd.read_parquet(summary_path.parent / "timeseries.parquet")
        last = ts.sort_values("step").iloc[-1]
        rows.append({"task": spec["task"], "network": spec["network"], "policy": spec["policy"],
                     "seed": spec["seed"], "rohe": float(last["rohe"]),
                     "cs": float(last["cum_successes"])})
    return pd.DataFrame(rows)


def _assert_close(ours: pd.DataFrame, hand: pd.DataFrame, keys: list[str]) -> None:
    merged = ours.merge(hand, on=keys, how="outer", validate="one_to_one", indicator=True)
    assert (merged["_merge"] == "both").all(), merged[merged["_merge"] != "both"]
    for a, b in (("rohe_mean", "rohe_m"), ("rohe_std", "rohe_s"),
                 ("cumulative_success_mean", "cs_m"), ("cumulative_success_std", "cs_s")):
        np.testing.assert_allclose(merged[a], merged[b], rtol=1e-12, atol=0, equal_nan=True)
    assert (merged["n_seeds"] == merged["n"]).all()


@pytest.fixture(scope="module")
def full_sweep(tmp_path_factory):
    sweep = tmp_path_factory.mktemp("agg") / "full"
    make_sweep(sweep, tasks=("ball_balance", "allegro_hand"), networks=("always", "5g"),
               policies=("random", "fd", "n_asa", "asa"), seeds=(0, 1, 2))
    result = aggregate_sweep(sweep)
    return sweep, result


def test_tables_match_independent_recomputation(full_sweep):
    sweep, result = full_sweep
    hand = _by_hand(sweep)
    assert len(hand) == result["n_jobs"] == 2 * 2 * 4 * 3

    t3 = pd.read_csv(sweep / "tables" / "table3.csv")
    g = hand.groupby(["network", "policy", "task"])
    hand3 = pd.DataFrame({"rohe_m": g["rohe"].mean(), "rohe_s": g["rohe"].std(ddof=1),
                          "cs_m": g["cs"].mean(), "cs_s": g["cs"].std(ddof=1),
                          "n": g["seed"].count()}).reset_index()
    _assert_close(t3, hand3, ["network", "policy", "task"])

    t1 = pd.read_csv(sweep / "tables" / "table1.csv")
    per_seed = hand.groupby(["policy", "task", "seed"])[["rohe", "cs"]].mean().reset_index()
    g = per_seed.groupby(["policy", "task"])
    hand1 = pd.DataFrame({"rohe_m": g["rohe"].mean(), "rohe_s": g["rohe"].std(ddof=1),
                          "cs_m": g["cs"].mean(), "cs_s": g["cs"].std(ddof=1),
                          "n": g["seed"].count()}).reset_index()
    _assert_close(t1, hand1, ["policy", "task"])
    assert (t1["n_networks"] == 2).all()
    # Rows in the paper's order: policies random, fd, n_asa, asa; tasks allegro before ball.
    assert t1["policy"].tolist()[::2] == ["random", "fd", "n_asa", "asa"]
    assert t1["task"].tolist()[:2] == ["allegro_hand", "ball_balance"]

    # The Markdown and LaTeX show the same numbers as "mean ± std".
    cell = hand1[(hand1.policy == "asa") & (hand1.task == "ball_balance")].iloc[0]
    md = (sweep / "tables" / "table1.md").read_text()
    row = next(line for line in md.splitlines() if line.startswith("| ASA |"))
    assert f"{cell.rohe_m:.2f} ± {cell.rohe_s:.2f}" in row
    assert f"{cell.cs_m:.2f} ± {cell.cs_s:.2f}" in row
    tex = (sweep / "tables" / "table1.tex").read_text()
    assert f"{cell.rohe_m:.2f} $\\pm$ {cell.rohe_s:.2f}" in tex and r"\toprule" in tex
    assert "Complete: every expected cell has all its seeds." in result["notes"]


def test_comparison_and_ratio_tables(full_sweep):
    sweep, _ = full_sweep
    t3 = pd.read_csv(sweep / "tables" / "table3.csv")
    comp = pd.read_csv(sweep / "tables" / "paper_comparison.csv")
    ref3 = pd.read_csv(aggregate.REFERENCE_DIR / "table3.csv")
    row = comp[(comp.network == "5g") & (comp.policy == "fd") & (comp.task == "allegro_hand")]
    ours = t3[(t3.network == "5g") & (t3.policy == "fd") & (t3.task == "allegro_hand")]
    paper = ref3[(ref3.network == "5g") & (ref3.policy == "fd") & (ref3.task == "allegro_hand")]
    assert row.ours_rohe.item() == pytest.approx(ours.rohe_mean.item(), rel=1e-12)
    assert row.paper_rohe.item() == paper.rohe.item() == 5.40

    ratios = pd.read_csv(sweep / "tables" / "asa_vs_best_baseline.csv")
    for (network, task), cells in t3.groupby(["network", "task"]):
        base = cells[~cells.policy.isin(["asa", "n_asa"])].set_index("policy")["rohe_mean"]
        asa = cells.set_index("policy")["rohe_mean"]["asa"]
        r = ratios[(ratios.network == network) & (ratios.task == task)
                   & (ratios.metric == "rohe")]
        assert r.best_baseline_ours.item() == base.idxmax()
        assert r.asa_ratio_ours.item() == pytest.approx(asa / base.max(), rel=1e-12)
    # The paper's side: Allegro Hand, mean over networks: ASA 11.29 / n-FD 9.02.
    r = ratios[(ratios.network == "mean") & (ratios.task == "allegro_hand")
               & (ratios.metric == "rohe")]
    assert r.best_baseline_paper.item() == "n_fd"
    assert r.asa_ratio_paper.item() == pytest.approx(11.29 / 9.02, rel=1e-12)


def test_paper_reference_ratios_reproduce_the_papers_claims():
    """The paper: "outperforms other baselines in RoHE by up to 1.25x, 1.31x, 1.83x, 3.37x"
    (Allegro, ANYmal, Ball Balance, Humanoid) = best of ASA/n-ASA over the best baseline."""
    ref1, _ = aggregate.reference_tables()
    ratios = aggregate.best_baseline_ratios(ref1, ["task"])
    rohe = ratios[ratios.metric == "rohe"].set_index("task")
    best_ours = rohe[["asa_ratio", "n_asa_ratio"]].max(axis=1).round(2)
    assert best_ours.to_dict() == {"allegro_hand": 1.25, "anymal": 1.31, "ball_balance": 1.83,
                                   "humanoid": 3.37}
    assert rohe.loc["humanoid", "best_baseline"] == "n_fd"


def test_figures_written(full_sweep):
    sweep, result = full_sweep
    stems = ["fig02_submodular_toy", "fig03_rohe", "fig04_connection_probabilities",
             "fig05_gain_over_best_baseline", "fig06_cum_human_actions", "fig07_cum_idle_time",
             "fig08_cum_hard_resets", "fig09_cum_reward", "fig10_cum_successes",
             "effort_matched"]
    for stem in stems:
        png, pdf = sweep / "figures" / f"{stem}.png", sweep / "figures" / f"{stem}.pdf"
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 5000
        assert pdf.read_bytes()[:5] == b"%PDF-" and pdf.stat().st_size > 5000
    assert sorted(Path(p).name for p in result["figures"]) == sorted(
        f"{s}.{e}" for s in stems for e in ("png", "pdf"))
    assert not list((sweep / "figures").glob("fig1[123]*"))  # not an ablation sweep
    gains = pd.read_csv(sweep / "tables" / "gain_over_best_baseline.csv")
    ratios = pd.read_csv(sweep / "tables" / "asa_vs_best_baseline.csv")
    np.testing.assert_allclose(gains["asa_gain_pct"], 100 * (ratios["asa_ratio_ours"] - 1),
                               rtol=1e-12)


@pytest.mark.slow
def test_aggregation_is_deterministic(full_sweep, tmp_path):
    sweep, _ = full_sweep
    copy = tmp_path / "full"  # same name, other place: the outputs must not depend on it
    shutil.copytree(sweep / "jobs", copy / "jobs")
    aggregate_sweep(copy)
    for folder in ("tables", "figures"):
        names = sorted(p.name for p in (sweep / folder).iterdir())
        assert names == sorted(p.name for p in (copy / folder).iterdir())
        for name in names:
            assert (sweep / folder / name).read_bytes() == (copy / folder / name).read_bytes(), name


def test_partial_sweep_says_what_is_missing(tmp_path):
    sweep = tmp_path / "partial"
    skip = frozenset({("ball_balance", "always", "asa", 1), ("ball_balance", "always", "asa", 2),
                      ("ball_balance", "5g", "fd", 0), ("ball_balance", "5g", "fd", 1),
                      ("ball_balance", "5g", "fd", 2)})
    specs = make_sweep(sweep, tasks=("ball_balance",), networks=("always", "5g"),
                       policies=("fd", "asa"), seeds=(0, 1, 2), skip=skip)
    failed = next(s for s in specs if (s["network"], s["policy"], s["seed"]) == ("always", "asa", 1))
    running = next(s for s in specs if (s["network"], s["policy"], s["seed"]) == ("always", "asa", 2))
    # The manifest as pipeline/run/manifest.py writes it; the failed job's traceback sits in its
    # error.txt (the manifest keeps only the last line).
    states = {s["job_id"]: {"task": s["task"], "network": s["network"], "policy": s["policy"],
                            "seed": s["seed"], "state": "done", "error": None, "spec": s}
              for s in specs}
    for s in specs:
        if (s["task"], s["network"], s["policy"], s["seed"]) in skip:
            states[s["job_id"]]["state"] = "pending"
    states[failed["job_id"]].update(state="failed", error="RuntimeError: injected fault")
    states[running["job_id"]]["state"] = "running"
    (sweep / "manifest.json").write_text(json.dumps({"format": 1, "name": "partial-sweep",
                                                     "jobs": states}))
    (sweep / "jobs" / failed["job_id"]).mkdir(parents=True)
    (sweep / "jobs" / failed["job_id"] / "error.txt").write_text(
        "Traceback (most recent call last):\n  ...\nRuntimeError: injected fault\n")
    (sweep / "jobs" / "broken").mkdir()
    (sweep / "jobs" / "broken" / "summary.json").write_text("{not json")
    (sweep / "jobs" / "broken" / "timeseries.parquet").write_bytes(b"")

    result = CliRunner().invoke(_cli_app(), ["aggregate", str(sweep), "--no-figures"])
    assert result.exit_code == 0, result.output
    out = result.output
    assert f"{failed['job_id']}: RuntimeError: injected fault" in out
    assert "always / asa / ball_balance: 1 of 3" in out
    assert "5g / fd / ball_balance (3 seeds expected)" in out
    assert "every cell of" not in out  # ball_balance has finished jobs: its cells one by one
    assert running["job_id"] in out and "not finished" in out
    assert "broken" in out and "unreadable" in out

    report = json.loads((sweep / "tables" / "report.json").read_text())
    missing = report["missing"]
    assert missing["expected_from"] == "manifest"
    assert list(missing["failed"]) == [failed["job_id"]]
    assert missing["cells_fewer_seeds"] == [{"network": "always", "policy": "asa",
                                             "task": "ball_balance", "n_seeds": 1,
                                             "expected": 3}]
    assert missing["cells_missing"] == [{"network": "5g", "policy": "fd",
                                         "task": "ball_balance", "n_seeds": 0, "expected": 3}]
    assert missing["unfinished"] == sorted(
        [s["job_id"] for s in specs if s["policy"] == "fd" and s["network"] == "5g"]
        + [running["job_id"]])
    md = (sweep / "tables" / "table3.md").read_text()
    assert "*" in next(line for line in md.splitlines() if line.startswith("| Always | ASA |"))
    assert "injected fault" in (sweep / "tables" / "NOTES.md").read_text()
    assert "partial-sweep" in (sweep / "tables" / "table1.md").read_text()  # manifest name
    t3 = pd.read_csv(sweep / "tables" / "table3.csv")
    one = t3[(t3.network == "always") & (t3.policy == "asa")].iloc[0]
    assert one.n_seeds == 1 and np.isnan(one.rohe_std)  # one seed: no std
    t1 = pd.read_csv(sweep / "tables" / "table1.csv")
    fd = t1[t1.policy == "fd"].iloc[0]
    assert fd.n_networks == 1  # fd has no 5g job: its seeds average over one network


def test_a_task_not_run_yet_is_one_note_line(tmp_path):
    """A grid run in parts (`--only task=...`): the cells of a task with no finished job are
    summed up in one line, those of a task under way listed one by one."""
    sweep = tmp_path / "parts"
    skip = frozenset({("allegro_hand", n, p, s) for n in ("always", "5g")
                      for p in ("fd", "asa") for s in (0, 1)} | {("ball_balance", "5g", "fd", 0),
                                                                 ("ball_balance", "5g", "fd", 1)})
    specs = make_sweep(sweep, tasks=("ball_balance", "allegro_hand"), networks=("always", "5g"),
                       policies=("fd", "asa"), seeds=(0, 1), skip=skip)
    jobs = {s["job_id"]: {"task": s["task"], "network": s["network"], "policy": s["policy"],
                          "seed": s["seed"], "error": None, "spec": s,
                          "state": "pending" if (s["task"], s["network"], s["policy"], s["seed"])
                          in skip else "done"} for s in specs}
    (sweep / "manifest.json").write_text(json.dumps({"format": 1, "name": "parts", "jobs": jobs}))
    aggregate_sweep(sweep, figures=False)
    notes = (sweep / "tables" / "NOTES.md").read_text()
    assert "5 cell(s) without any finished job" in notes
    assert "every cell of allegro_hand (4 cells, 8 jobs): no allegro_hand job has finished" in notes
    assert "always / fd / allegro_hand" not in notes
    assert "5g / fd / ball_balance (2 seeds expected)" in notes


def test_without_manifest_missing_seeds_are_inferred(tmp_path):
    sweep = tmp_path / "nomanifest"
    make_sweep(sweep, tasks=("ball_balance",), networks=("always",), policies=("fd", "asa"),
               seeds=(0, 1), skip=frozenset({("ball_balance", "always", "fd", 1)}))
    result = aggregate_sweep(sweep, figures=False)
    assert result["missing"]["cells_fewer_seeds"] == [
        {"network": "always", "policy": "fd", "task": "ball_balance", "n_seeds": 1,
         "expected": 2}]
    assert "inferred" in result["missing"]["expected_from"]


@pytest.mark.slow
def test_ablation_stages_off_spec_defaults_centre_on_their_shared_cell(tmp_path):
    """Stages whose shared default is not that of rules.md#defaults (2 humans, like
    configs/quick_ablations.yaml): every variant has as many jobs, and the main variant is
    the cell the others differ from in one field, so all three ablation groups are found
    (n_humans = 1 comes first in canonical order and would leave t_T and t_R without a
    group)."""
    sweep = tmp_path / "stages"
    cells = [{"n_humans": h} for h in (1, 2, 4)] + [{"t_T": t} for t in (1, 25)] + [
        {"t_R": r} for r in (1, 10)]
    for cell in cells:
        for seed in (0, 1):
            write_job(sweep, make_spec("ball_balance", "always", "asa", seed, **cell))
    result = aggregate_sweep(sweep, figures=False)
    main = json.loads(result["variant"])
    assert (main["n_humans"], main["t_T"], main["t_R"]) == (2, 5, 5)
    table = pd.read_csv(sweep / "tables" / "ablations.csv")
    values = {f: table[table.field == f].value.tolist() for f in ("n_humans", "t_T", "t_R")}
    assert values == {"n_humans": [1, 2, 4], "t_T": [1, 5, 25], "t_R": [1, 5, 10]}


@pytest.mark.slow
def test_ablation_sweep_draws_figures_11_and_keeps_tables_on_the_main_variant(tmp_path):
    sweep = tmp_path / "ablation"
    for n_humans in (1, 2, 5):
        for seed in (0, 1):
            write_job(sweep, make_spec("ball_balance", "always", "asa", seed, n_humans=n_humans,
                                       n_robots=20))
    for seed in (0, 1):  # t_T = 25 beside the n_humans = 5 point: two t_T values
        write_job(sweep, make_spec("ball_balance", "always", "asa", seed, t_T=25, n_humans=5,
                                   n_robots=20))
    result = aggregate_sweep(sweep)
    figures = {Path(p).name for p in result["figures"]}
    assert {"fig11_ablation_n_humans.png", "fig11_ablation_n_humans.pdf",
            "fig12_ablation_t_T.png"} <= figures
    assert not any(name.startswith("fig13") for name in figures)
    # Four variants with two jobs each; the tie goes to the one closest to the default values
    # (rules.md#defaults: n_humans = 5).
    assert json.loads(result["variant"])["n_humans"] == 5
    t3 = pd.read_csv(sweep / "tables" / "table3.csv")
    assert t3.n_seeds.tolist() == [2]
    assert sum("left out of Tables 1 and 3" in n for n in result["notes"]) == 3
    # The ablation table: per varied value, mean and std over seeds from the Parquet files.
    hand = []
    for summary_path in sorted(sweep.glob("jobs/*/summary.json")):
        spec = json.loads(summary_path.read_text())["spec"]
        last = pd.read_parquet(summary_path.parent / "timeseries.parquet").iloc[-1]
        hand.append({"n_humans": spec["n_humans"], "t_T": spec["t_T"], "rohe": last["rohe"],
                     "idle": last["cum_idle"]})
    hand = pd.DataFrame(hand)
    table = pd.read_csv(sweep / "tables" / "ablations.csv")
    rows = table[table.field == "n_humans"]
    assert rows.value.tolist() == [1, 2, 5] and (rows.n_seeds == 2).all()
    expect = hand[hand.t_T == 5].groupby("n_humans")
    np.testing.assert_allclose(rows.rohe_mean, expect["rohe"].mean(), rtol=1e-12)
    np.testing.assert_allclose(rows.cumulative_idle_std, expect["idle"].std(ddof=1), rtol=1e-12)
    assert table[table.field == "t_T"].value.tolist() == [5, 25]
    assert (sweep / "tables" / "ablations.md").is_file()


def test_toy_picks_come_from_the_allocators():
    from pipeline.read import toy2d
    from workers.allocation import cosine_similarity

    picks = toy2d.toy_picks(n_robots=40, n_picks=5, seed=3)
    u = picks["u"]
    # score-based = the 5 most uncertain robots
    assert sorted(picks["score"].tolist()) == sorted(np.argsort(-u)[:5].tolist())
    # submodular = plain greedy facility location on M = cos(features) * u, by hand
    M = cosine_similarity(toy2d.state_features(picks["xy"])) * u[:, None]
    chosen, cover = [], np.zeros(len(u))
    for _ in range(5):
        gains = np.maximum(M - cover[:, None], 0.0).sum(axis=0)
        gains[chosen] = -1
        j = int(np.argmax(gains))
        chosen.append(j)
        cover = np.maximum(cover, M[:, j])
    assert picks["submodular"].tolist() == chosen
    assert picks["coverage_submodular"] == pytest.approx(cover.sum(), rel=1e-12)
    assert picks["coverage_submodular"] > picks["coverage_score"]
    assert len(set(picks["submodular"].tolist())) == 5


def test_missing_sweep_folder_is_a_clear_error(tmp_path):
    with pytest.raises(FileNotFoundError, match="sweep folder not found"):
        aggregate_sweep(tmp_path / "nope")


def _cli_app():
    from pipeline.cli import app

    return app


def test_ablations_config_jobs_fall_into_the_three_ablations(tmp_path):
    """Jobs with the exact specs the sweep driver builds from configs/ablations.yaml (one
    task, steps shortened alike) give the three ablation groups of Figures 11-13 and keep
    Tables 1 and 3 on the shared default point."""
    from pipeline.config import expand, load_config
    from tasks.paths import CONFIGS

    sweep = tmp_path / "ablations"
    jobs = [j for j in expand(load_config(CONFIGS / "ablations.yaml"))
            if j.task == "ball_balance"]
    for job in jobs:
        spec = job.spec(sweep / "jobs" / job.job_id)
        write_job(sweep, {**spec, "steps": 30})
    result = aggregate_sweep(sweep, figures=False)
    table = pd.read_csv(sweep / "tables" / "ablations.csv")
    values = {f: table[table.field == f].value.tolist() for f in ("n_humans", "t_T", "t_R")}
    assert values == {"n_humans": [1, 5, 10, 25, 50], "t_T": [1, 5, 25, 100, 500],
                      "t_R": [1, 5, 10, 25, 50]}
    assert (table.n_seeds == 3).all() and set(table.policy) == {"asa"}
    main = json.loads(result["variant"])
    assert (main["n_humans"], main["t_T"], main["t_R"]) == (5, 5, 5)
    t3 = pd.read_csv(sweep / "tables" / "table3.csv")
    assert t3[["network", "policy", "task", "n_seeds"]].values.tolist() == [
        ["always", "asa", "ball_balance", 3]]


@pytest.mark.slow
def test_paper_config_cells_match_the_reference_tables(tmp_path):
    """Seed 0 of configs/paper.yaml (130 jobs, shortened): every Table 1 and Table 3 cell
    has its paper value beside it (same task, network and policy names as the reference)."""
    from pipeline.config import expand, load_config
    from tasks.paths import CONFIGS

    sweep = tmp_path / "paper"
    jobs = [j for j in expand(load_config(CONFIGS / "paper.yaml")) if j.seed == 0]
    assert len(jobs) == 130
    for job in jobs:
        write_job(sweep, {**job.spec(sweep / "jobs" / job.job_id), "steps": 20, "n_robots": 10})
    aggregate_sweep(sweep, figures=False)
    comp = pd.read_csv(sweep / "tables" / "paper_comparison.csv")
    assert len(comp) == 26 + 130
    assert comp[["paper_rohe", "paper_cumulative_success"]].notna().all().all()
    ratios = pd.read_csv(sweep / "tables" / "asa_vs_best_baseline.csv")
    assert len(ratios) == (1 + 5) * 4 * 2 and ratios["asa_ratio_paper"].notna().all()


def test_per_policy_hyperparameter_overrides_stay_in_one_table(tmp_path):
    # quick.yaml tunes t_W for some policies only: all policies must still share Table 3.
    sweep = tmp_path / "sweep"
    for policy in ("random", "fd", "asa"):
        for seed in (0, 1):
            overrides = {"policy_params": {"t_W": 175}} if policy != "random" else {}
            write_job(sweep, make_spec("ball_balance", "always", policy, seed,
                                       overrides=overrides))
    aggregate_sweep(sweep, figures=False)
    table = pd.read_csv(sweep / "tables" / "table3.csv")
    assert sorted(table["policy"].unique()) == ["asa", "fd", "random"]


def test_quick_claim_configs_expand_as_their_headers_say():
    """configs/quick_ablations.yaml: ASA on always, 3 seeds x (4 + 3 + 3) values = 30 jobs,
    the stage default (2 humans, t_T = t_R = 5) once; configs/quick_changing.yaml: ASA and
    n-ASA on changing_scarce, 10 seeds. Both keep quick_effort's calibrated thresholds."""
    from pipeline.config import expand, load_config
    from tasks.paths import CONFIGS

    effort = {j.policy: j.settings["policy_params"]
              for j in expand(load_config(CONFIGS / "quick_effort.yaml"))}
    ablations = expand(load_config(CONFIGS / "quick_ablations.yaml"))
    assert len(ablations) == 30 and {(j.policy, j.network) for j in ablations} == {
        ("asa", "always")}
    values = {s: sorted({j.stages[s] for j in ablations if s in j.stages})
              for s in ("n_human", "t_T", "t_R")}
    assert values == {"n_human": [1, 2, 4, 8], "t_T": [1, 5, 25, 100], "t_R": [1, 5, 10, 25]}
    shared = [j for j in ablations if len(j.stages) == 3]
    assert len(shared) == 3 and all(
        (j.settings["n_humans"], j.settings["t_T"], j.settings["t_R"]) == (2, 5, 5)
        for j in shared)
    assert all(j.settings["policy_params"] == effort["asa"] for j in ablations)
    changing = expand(load_config(CONFIGS / "quick_changing.yaml"))
    assert sorted((j.policy, j.seed) for j in changing) == [
        (p, s) for p in ("asa", "n_asa") for s in range(10)]
    assert {j.network for j in changing} == {"changing_scarce"}
    assert all(j.settings["policy_params"] == effort[j.policy] for j in changing)


def test_every_shipped_sweep_file_loads_and_expands():
    """Each configs/*.yaml (generated ones too) passes validation and yields jobs with
    distinct ids."""
    from pipeline.config import expand, load_config
    from tasks.paths import CONFIGS

    files = sorted(CONFIGS.glob("*.yaml"))
    assert {"quick.yaml", "paper.yaml", "ablations.yaml"} <= {f.name for f in files}
    for path in files:
        jobs = expand(load_config(path))
        ids = [j.job_id for j in jobs]
        assert ids and len(set(ids)) == len(ids), path.name


def test_a_tasks_own_learner_setting_is_not_a_variant_but_an_ablation_over_it_is():
    from pipeline.read.results import task_learner_settings, variant_of

    def spec(task, pairs, seed=0):
        learner = {} if pairs is None else {"pretrain_pairs": pairs}
        return {"task": task, "network": "always", "policy": "asa", "seed": seed,
                "overrides": {"learner": {"batch": 256, **learner}}}

    # The paper grid: anymal pretrains on 1000 pairs in every job, ball_balance on the default.
    grid = [spec("anymal", 1000, s) for s in range(3)] + [spec("ball_balance", None, s)
                                                          for s in range(3)]
    own = task_learner_settings(grid)
    assert own["anymal"] == {"pretrain_pairs", "batch"} and own["ball_balance"] == {"batch"}
    assert len({variant_of(s, own) for s in grid}) == 1
    assert len({variant_of(s) for s in grid}) == 2  # without the sweep's context: two
    # An ablation over the pairs within a task stays one variant per value.
    ablation = [spec("anymal", p) for p in (500, 1000, 5000)]
    own = task_learner_settings(ablation)
    assert own["anymal"] == {"batch"}
    assert len({variant_of(s, own) for s in ablation}) == 3
