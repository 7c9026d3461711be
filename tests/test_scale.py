"""The scale stage (configs/scale.yaml, configs/quick_scale.yaml): one value N sets
n_robots = N and n_humans = N / 20; the jobs it expands to, the errors for bad values, a
run through `fleetpipe sweep`, and its table, figure and claim."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml
from synthetic_sweep import make_sweep
from typer.testing import CliRunner

from pipeline.cli import app
from pipeline.config import ConfigError, expand, job_id_of_spec, load_config, parse_config

FAKE_JOB = f"{Path(__file__).with_name('sweep_fake_job.py')}:run_job"
POLICIES = {"random", "fd", "n_asa", "asa"}
NETWORKS = {"always", "mixed_scarce"}


def _scale_config(tmp_path: Path, values) -> Path:
    path = tmp_path / "bad_scale.yaml"
    path.write_text(yaml.safe_dump({"extends": "quick_scale", "name": "bad_scale",
                                    "stages": {"scale": values}}))
    return path


def test_scale_stage_expands_to_fleet_sizes_with_one_human_per_20_robots() -> None:
    loaded = load_config("scale")
    jobs = expand(loaded, "scale")
    assert len(jobs) == 3 * 4 * 2 * 3
    assert {(j.settings["n_robots"], j.settings["n_humans"]) for j in jobs} == {
        (100, 5), (1000, 50), (10000, 500)}
    assert all(j.stages == {"scale": j.settings["n_robots"]} for j in jobs)
    assert all((j.settings["steps"], j.settings["t_T"], j.settings["t_R"], j.settings["t_B"])
               == (2000, 5, 5, 5) for j in jobs)
    assert {j.task for j in jobs} == {"ball_balance"}
    assert {j.policy for j in jobs} == POLICIES and {j.network for j in jobs} == NETWORKS
    assert {j.seed for j in jobs} == {0, 1, 2}
    cells = {(j.network, j.policy, j.seed, j.settings["n_robots"]) for j in jobs}
    assert len(cells) == len(jobs)  # every cell once
    ids = [j.job_id for j in jobs]
    assert len(set(ids)) == len(ids)
    # Stable: the same ids on every expansion, from the spec alone too, and pinned.
    assert ids == [j.job_id for j in expand(load_config("scale"), "scale")]
    assert all(job_id_of_spec(j.spec("/out")) == j.job_id for j in jobs[::11])
    by_cell = {(j.network, j.policy, j.seed, j.settings["n_robots"]): j.job_id for j in jobs}
    # (with the learner the stage sizes for N = 10,000: rules.md#learner-fleet-scale)
    assert by_cell[("mixed_scarce", "asa", 2, 10000)] == "ball_balance-mixed_scarce-asa-s2-072991a5"
    # N = 100 is the config's default cell: the same job as without the stage.
    default = parse_config({k: v for k, v in loaded.raw.items() if k != "stages"})
    assert {j.job_id for j in expand(default)} == {j.job_id for j in jobs
                                                   if j.settings["n_robots"] == 100}
    # Dry-run and --only know the stage by its name and values.
    result = CliRunner().invoke(app, ["sweep", "scale", "--stage", "scale", "--dry-run",
                                      "--only", "scale=1000,policy=asa", "--out", "/nonexistent"])
    assert result.exit_code == 0, result.output
    lines = result.output.strip().splitlines()
    assert len(lines) == 1 + 2 * 3 and all("n_robots=1000" in line for line in lines[1:])


def test_quick_scale_is_the_stage_at_ci_size() -> None:
    jobs = expand(load_config("quick_scale"), "scale")
    assert len(jobs) == 3 * 4 * 2 * 2
    assert {(j.settings["n_robots"], j.settings["n_humans"]) for j in jobs} == {
        (20, 1), (40, 2), (80, 4)}
    assert {j.policy for j in jobs} == POLICIES and {j.network for j in jobs} == NETWORKS
    assert all(j.settings["backend"] == "cpu" and j.settings["device"] == "cpu"
               and j.settings["steps"] == 100 and j.settings["learner"]["hidden"] == 16
               for j in jobs)
    full = {j.job_id for j in expand(load_config("scale"))}
    assert not full & {j.job_id for j in jobs}


@pytest.mark.parametrize(("values", "where", "bad"), [
    ([20, 30], "stages.scale[1]", "N = 30"), ([25], "stages.scale[0]", "N = 25"),
    ([0, 20], "stages.scale[0]", "N = 0"), ([-40], "stages.scale[0]", "N = -40")])
def test_bad_fleet_size_is_refused_naming_field_value_and_valid_values(
        tmp_path: Path, values, where, bad) -> None:
    path = _scale_config(tmp_path, values)
    with pytest.raises(ConfigError) as info:
        load_config(path)
    message = str(info.value)
    for text in (where, bad, "not a positive multiple of 20", "n_humans = N / 20",
                 "valid values of stage 'scale'", "100, 1000, 10000"):
        assert text in message, f"{text!r} not in:\n{message}"
    assert f"stages: {where}" not in message  # the field named once
    # On the command line: the message, exit code 2, no traceback.
    result = CliRunner().invoke(app, ["sweep", str(path), "--dry-run"])
    assert result.exit_code == 2 and where in result.output and bad in result.output
    assert "Traceback" not in result.output
    assert result.exception is None or isinstance(result.exception, SystemExit)


def test_other_bad_scale_values_keep_the_generic_messages(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match=r"stage 'scale': repeated value\(s\) \[20\]"):
        load_config(_scale_config(tmp_path, [20, 20]))
    with pytest.raises(ConfigError, match=r"stages\.scale\[0\]: .*\(got '100'\)"):
        load_config(_scale_config(tmp_path, ["100"]))


def test_mixed_scarce_holds_its_exact_split_at_10000_robots() -> None:
    from workers.networks import make_network

    network = make_network("mixed_scarce", 10_000, seed=3, total_steps=2000)
    p = network.initial_p
    assert p.shape == (10_000,) and int((p == 0.9).sum()) == 7000 and int((p == 0.1).sum()) == 3000


# ----------------------------------------------------------------------------- reading


def _synthetic_scale_sweep(sweep: Path, seeds=(0, 1, 2)) -> None:
    for n in (20, 40, 80):
        make_sweep(sweep, tasks=("ball_balance",), networks=tuple(sorted(NETWORKS)),
                   policies=("random", "fd", "n_asa", "asa"), seeds=seeds, n_robots=n,
                   n_humans=n // 20)


@pytest.mark.slow
def test_scale_table_figure_and_claim_from_a_synthetic_sweep(tmp_path: Path) -> None:
    from pipeline.read.aggregate import aggregate_sweep
    from pipeline.read.figures import figure_info

    sweep = tmp_path / "scale"
    _synthetic_scale_sweep(sweep)
    result = aggregate_sweep(sweep)
    table = pd.read_csv(sweep / "tables" / "scale.csv")
    assert len(table) == 2 * 4 * 3 and (table["n_seeds"] == 3).all()
    assert (table["n_robots"] == 20 * table["n_humans"]).all()
    assert sorted(set(table["n_robots"])) == [20, 40, 80]
    # Each cell's numbers equal the mean and sample std of the jobs' last Parquet rows.
    hand = []
    for path in sorted(sweep.glob("jobs/*/summary.json")):
        spec = json.loads(path.read_text())["spec"]
        last = pd.read_parquet(path.parent / "timeseries.parquet").iloc[-1]
        hand.append({"network": spec["network"], "policy": spec["policy"],
                     "n_robots": spec["n_robots"], "rohe": last["rohe"],
                     "effort": last["cum_human_effort"], "cs": last["cum_successes"]})
    expect = pd.DataFrame(hand).groupby(["network", "policy", "n_robots"])
    merged = table.merge(expect.agg(rohe=("rohe", "mean"), rohe_s=("rohe", "std"),
                                    effort=("effort", "mean"), cs=("cs", "mean")).reset_index(),
                         on=["network", "policy", "n_robots"], validate="one_to_one")
    np.testing.assert_allclose(merged["rohe_mean"], merged["rohe"], rtol=1e-12)
    np.testing.assert_allclose(merged["rohe_std"], merged["rohe_s"], rtol=1e-12)
    np.testing.assert_allclose(merged["cumulative_human_effort_mean"], merged["effort"],
                               rtol=1e-12)
    np.testing.assert_allclose(merged["cumulative_success_mean"], merged["cs"], rtol=1e-12)
    assert (sweep / "tables" / "scale.md").is_file() and (sweep / "tables" / "scale.tex").is_file()
    # The figure, registered like the others.
    assert figure_info("fleet_scale") is not None
    assert {Path(p).name for p in result["figures"]} >= {"fleet_scale.png", "fleet_scale.pdf"}
    assert not any(Path(p).name.startswith("fig11") for p in result["figures"])
    # Claim (e): one part per network and N, each judged by the usual rule.
    claims = {c["id"]: c for c in json.loads((sweep / "tables" / "claims.json").read_text())}
    assert list(claims) == ["a", "b", "c", "d", "e"]
    parts = claims["e"]["parts"]
    assert [(p["network"], p["n_robots"], p["n_humans"]) for p in parts] == [
        (net, n, n // 20) for net in ("always", "mixed_scarce") for n in (20, 40, 80)]
    assert all(p["verdict"] in ("holds", "contradicted", "inconclusive") for p in parts)
    for p in parts:  # the estimate is ASA's mean minus FD's
        assert p["difference"]["estimate"] == pytest.approx(
            p["means"]["asa"]["estimate"] - p["means"]["fd"]["estimate"])
    md = (sweep / "tables" / "claims.md").read_text()
    assert "## (e)" in md and "Mixed-Scarce / N = 80 (H = 4): ASA vs FD" in md
    # The report page shows the table among the ablations and the figure with its caption.
    from pipeline.read.report import build_report

    page = build_report(sweep)
    assert "Fleet scale: final values per fleet size N" in page
    assert page.index("Ablations") < page.index("Fleet scale: final values per fleet size N")
    assert "fleet scale: RoHE, cumulative success and human effort" in page


def test_scale_claim_is_left_out_without_the_stage_and_untestable_on_one_seed(tmp_path):
    from pipeline.read.claims import evaluate_claims, scale_rows
    from pipeline.read.results import load_sweep, main_variant, results_frame

    plain = tmp_path / "plain"
    make_sweep(plain, tasks=("ball_balance",), policies=("fd", "asa"), seeds=(0,), steps=10)
    frame = results_frame(load_sweep(plain))
    variant = main_variant(frame["variant"].tolist())
    assert scale_rows(frame, variant).empty
    assert [c["id"] for c in evaluate_claims(frame, variant)["claims"]] == ["a", "b", "c", "d"]
    one = tmp_path / "one_seed"
    for n in (20, 40):
        make_sweep(one, tasks=("ball_balance",), networks=("always",), policies=("fd", "asa"),
                   seeds=(0,), steps=10, n_robots=n, n_humans=n // 20)
    # A job off the 1-to-20 ratio is no part of the stage.
    make_sweep(one, tasks=("ball_balance",), networks=("always",), policies=("fd", "asa"),
               seeds=(0,), steps=10, n_robots=40, n_humans=1)
    frame = results_frame(load_sweep(one))
    variant = main_variant(frame["variant"].tolist())
    rows = scale_rows(frame, variant)
    assert sorted(set(zip(rows["n_robots"], rows["n_humans"], strict=True))) == [(20, 1), (40, 2)]
    claim = evaluate_claims(frame, variant)["claims"][-1]
    assert claim["id"] == "e" and claim["verdict"] == "not testable"
    assert all("fewer than 2 seeds" in p["reason"] for p in claim["parts"])


# ----------------------------------------------------------------------------- sweeps


@pytest.mark.slow
def test_quick_scale_runs_through_fleetpipe_sweep(tmp_path: Path, local_ray) -> None:
    """Every job of the stage through the driver (the fake job: the same files in
    milliseconds), aggregated: the scale table, figure and claim come out."""
    out = tmp_path / "quick_scale"
    result = CliRunner().invoke(app, ["sweep", "quick_scale", "--stage", "scale", "--out",
                                      str(out), "--no-tracking", "--job-fn", FAKE_JOB])
    assert result.exit_code == 0, result.output
    summaries = [json.loads(p.read_text()) for p in out.glob("jobs/*/summary.json")]
    assert len(summaries) == 48
    assert {(s["spec"]["n_robots"], s["spec"]["n_humans"]) for s in summaries} == {
        (20, 1), (40, 2), (80, 4)}
    table = pd.read_csv(out / "tables" / "scale.csv")
    assert len(table) == 2 * 4 * 3 and (table["n_seeds"] == 2).all()
    assert (out / "figures" / "fleet_scale.png").is_file()
    claims = json.loads((out / "tables" / "claims.json").read_text())
    assert claims[-1]["id"] == "e" and len(claims[-1]["parts"]) == 2 * 3


@pytest.mark.slow
def test_quick_scale_real_jobs_on_the_cpu(tmp_path: Path, local_ray) -> None:
    """Real fleet jobs of the stage (one seed, two policies, mixed_scarce) at N = 20, 40,
    80: each runs its N robots and N / 20 humans to the end."""
    out = tmp_path / "real"
    result = CliRunner().invoke(app, ["sweep", "quick_scale", "--stage", "scale", "--out",
                                      str(out), "--no-tracking", "--only",
                                      "network=mixed_scarce,policy=asa|fd,seed=0"])
    assert result.exit_code == 0, result.output
    summaries = [json.loads(p.read_text()) for p in out.glob("jobs/*/summary.json")]
    assert sorted((s["spec"]["n_robots"], s["spec"]["n_humans"], s["spec"]["policy"])
                  for s in summaries) == [(n, n // 20, p) for n in (20, 40, 80)
                                          for p in ("asa", "fd")]
    for s in summaries:
        frame = pd.read_parquet(out / "jobs" / s["job_id"] / "timeseries.parquet")
        assert len(frame) == 100 and frame["cum_human_effort"].iat[-1] >= 0
    assert (out / "figures" / "fleet_scale.png").is_file()
