"""Networks (rules.md#networks): profiles, bounds, ramp, data, shipped vectors, seeds, draws."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from tasks.paths import DATA_DIR, DATA_ENV_VAR, data_dir
from workers import networks
from workers.networks import (
    NETWORK_NAMES,
    NetworkDataError,
    connect,
    export_network_vectors,
    fiveg_link_quality,
    group_means,
    load_shipped,
    make_network,
    ookla_region_p,
    sha256_of,
)

DATA = DATA_DIR  # the repository's own data/networks/ (never skipped: the CSVs are tracked)
OOKLA = DATA / networks.OOKLA_CSV
FIVEG = DATA / networks.FIVEG_CSV
T = 10_000
FIVEG_MIN_LIVE = 0.48 + 0.52 * 0.4  # the lowest p outside an outage


# --- independent re-derivations from the CSVs (plain pandas, no code shared with the module) ---

def ookla_by_hand() -> np.ndarray:
    table = pd.read_csv(OOKLA).sort_values("region number")
    x = np.log(1.0 + table["avg_d_kbps"].to_numpy())
    return 0.5 + 0.5 * (x - x.min()) / (x.max() - x.min())


def fiveg_by_hand(n: int, rule: str = "or") -> np.ndarray:
    table = pd.read_csv(FIVEG)
    groups = np.array_split(np.arange(len(table)), n)
    upload = np.array([table["upload"].to_numpy()[g].mean() for g in groups])
    thr_raw = np.log(1.0 + np.array([table["upload-throughput"].to_numpy()[g].mean()
                                     for g in groups]))
    lat = (upload - upload.min()) / (upload.max() - upload.min())
    thr = (thr_raw - thr_raw.min()) / (thr_raw.max() - thr_raw.min())
    outage = (lat > 0.6) | (thr < 0.4) if rule == "or" else (lat > 0.6) & (thr < 0.4)
    return np.where(outage, 0.015, 0.48 + 0.52 * thr)


# --- names, options, inputs -------------------------------------------------------------------

def test_unknown_name_lists_valid_names():
    with pytest.raises(ValueError, match="unknown network 'fiveg'") as err:
        make_network("fiveg", 100, 0, T)
    for name in NETWORK_NAMES:
        assert name in str(err.value)


@pytest.mark.parametrize("name, options, match", [
    ("mixed_scarce", {"ratio": 0.5}, r"unknown option\(s\) \['ratio'\].*high_fraction, p_high"),
    ("always", {"p": 0.5}, r"valid options: \(none\)"),
    ("mixed_scarce", {"high_fraction": 1.5}, "high_fraction must be a number in"),
    ("changing_scarce", {"ramp_start": 0.8, "ramp_end": 0.2}, "ramp_start < ramp_end"),
    ("ookla", {"region_order": "random"}, "region_order must be 'index' or 'permuted'"),
    ("5g", {"outage_rule": "xor"}, "outage_rule must be 'or' or 'and'"),
    ("gilbert_elliott", {"n_cells": 0}, "n_cells must be null or an integer"),
    ("gilbert_elliott", {"good_to_bad": 0.0, "bad_to_good": 0.0}, "good_to_bad \\+ bad_to_good"),
])
def test_bad_options_are_refused_clearly(name, options, match):
    with pytest.raises(ValueError, match=match):
        make_network(name, 100, 0, T, **options)


def test_bad_sizes_and_steps_are_refused():
    with pytest.raises(ValueError, match="n_robots must be a positive integer"):
        make_network("always", 0, 0, T)
    with pytest.raises(ValueError, match="seed must be a non-negative integer"):
        make_network("always", 10, -1, T)
    with pytest.raises(ValueError, match="total_steps"):
        make_network("always", 10, 0, 0)
    net = make_network("mixed_scarce", 10, 0, 50)
    with pytest.raises(ValueError, match=r"step t=50 outside 0..49"):
        net.p(50)
    with pytest.raises(ValueError, match="outside"):
        net.p(-1)


def test_returned_vectors_are_read_only():
    for name in ("always", "mixed_scarce", "changing_scarce", "gilbert_elliott"):
        net = make_network(name, 20, 0, 100)
        for p in (net.initial_p, net.p(0), net.p(50), net.p(99)):
            assert p.dtype == np.float64 and p.shape == (20,)
            with pytest.raises(ValueError):
                p[0] = 0.5


# --- always, mixed_scarce, changing_scarce -----------------------------------------------------

def test_always_is_one():
    net = make_network("always", 100, 3, T)
    for t in (0, 1234, T - 1):
        np.testing.assert_array_equal(net.p(t), np.ones(100))
    assert net.p(0).mean() == 1.0 and not net.time_varying


@pytest.mark.parametrize("seed", [0, 1, 2, 17])
def test_mixed_scarce_is_exactly_70_30(seed):
    p = make_network("mixed_scarce", 100, seed, T).initial_p
    assert np.count_nonzero(p == 0.9) == 70
    assert np.count_nonzero(p == 0.1) == 30
    assert p.mean() == pytest.approx(0.66, abs=1e-12)


def test_mixed_scarce_other_sizes_round_the_split():
    assert np.count_nonzero(make_network("mixed_scarce", 10, 0, T).initial_p == 0.9) == 7
    assert np.count_nonzero(make_network("mixed_scarce", 7, 0, T).initial_p == 0.9) == 5
    p = make_network("mixed_scarce", 1000, 0, T, high_fraction=0.29, p_high=0.8,
                     p_low=0.05).initial_p
    assert np.count_nonzero(p == 0.8) == 290 and np.count_nonzero(p == 0.05) == 710


def test_changing_scarce_ramp_values():
    seed = 4
    net = make_network("changing_scarce", 100, seed, T)
    start = make_network("mixed_scarce", 100, seed, T).initial_p
    high = start == 0.9
    assert net.time_varying
    np.testing.assert_array_equal(net.initial_p, start)  # starts as mixed_scarce, same seed
    for t in (0, 1000, 2000):  # constant up to ramp_start = 0.2 T
        np.testing.assert_array_equal(net.p(t), start)
    quarter = net.p(3500)  # a quarter of the way: 0.9 - 0.2 and 0.1 + 0.2
    np.testing.assert_allclose(quarter[high], 0.7, rtol=0, atol=1e-12)
    np.testing.assert_allclose(quarter[~high], 0.3, rtol=0, atol=1e-12)
    np.testing.assert_allclose(net.p(5000), 0.5, rtol=0, atol=1e-12)  # mid-ramp: all 0.5
    for t in (8000, 9000, T - 1):  # swapped from ramp_end = 0.8 T on, exactly
        np.testing.assert_array_equal(net.p(t)[high], 0.1)
        np.testing.assert_array_equal(net.p(t)[~high], 0.9)
    # Linear in between: the high group falls by 0.8 / 6000 per step.
    for t in (2001, 4321, 7999):
        np.testing.assert_allclose(net.p(t)[high], 0.9 - 0.8 * (t - 2000) / 6000, atol=1e-12)
        np.testing.assert_allclose(net.p(t)[~high], 0.1 + 0.8 * (t - 2000) / 6000, atol=1e-12)


def test_changing_scarce_configurable_ramp():
    net = make_network("changing_scarce", 50, 0, 1000, ramp_start=0.0, ramp_end=0.5)
    high = net.initial_p == 0.9
    np.testing.assert_allclose(net.p(250)[high], 0.5, atol=1e-12)
    np.testing.assert_array_equal(net.p(500)[high], 0.1)
    series = np.array([net.p(t)[high][0] for t in range(1000)])
    assert np.all(np.diff(series) <= 1e-15)  # monotone fall


# --- ookla ---------------------------------------------------------------------------------

def test_ookla_bounds_and_formula():
    net = make_network("ookla", 100, 0, T)
    p = net.initial_p
    assert p.min() == 0.5 and p.max() == 1.0
    assert np.all((p >= 0.5) & (p <= 1.0))
    np.testing.assert_allclose(p, ookla_by_hand(), rtol=0, atol=1e-14)  # robot i = region i
    assert net.source == str(OOKLA)


def test_ookla_region_rules_for_other_sizes():
    regions = ookla_by_hand()
    np.testing.assert_allclose(make_network("ookla", 30, 0, T).initial_p, regions[:30], atol=1e-14)
    np.testing.assert_allclose(make_network("ookla", 250, 0, T).initial_p,
                               regions[np.arange(250) % 100], atol=1e-14)
    # permuted, N = 100: a permutation of the 100 regions; N = 250: each region 2 or 3 times.
    p = make_network("ookla", 100, 5, T, region_order="permuted").initial_p
    np.testing.assert_allclose(np.sort(p), np.sort(regions), atol=1e-14)
    assert not np.allclose(p, regions)
    p = make_network("ookla", 250, 5, T, region_order="permuted").initial_p
    idx = np.abs(p[:, None] - regions[None, :]).argmin(axis=1)
    counts = np.bincount(idx, minlength=100)
    assert counts.sum() == 250 and set(counts) <= {2, 3}


# --- 5g --------------------------------------------------------------------------------------

def test_5g_values_floor_and_formula():
    p = make_network("5g", 100, 0, T).initial_p
    outage = p == 0.015
    assert outage.sum() >= 1  # the outage floor is there
    assert np.all(outage | ((p >= FIVEG_MIN_LIVE) & (p <= 1.0)))
    expected = fiveg_by_hand(100)
    np.testing.assert_allclose(np.sort(p), np.sort(expected), rtol=0, atol=1e-13)  # shuffled
    np.testing.assert_allclose(make_network("5g", 100, 0, T, shuffle=False).initial_p,
                               expected, rtol=0, atol=1e-13)


def test_5g_other_sizes_and_the_paper_outage_rule():
    for n in (37, 100, 1000):
        np.testing.assert_allclose(make_network("5g", n, 1, T, shuffle=False).initial_p,
                                   fiveg_by_hand(n), rtol=0, atol=1e-13)
    p_or = make_network("5g", 100, 1, T, shuffle=False).initial_p
    p_and = make_network("5g", 100, 1, T, shuffle=False, outage_rule="and").initial_p
    np.testing.assert_allclose(p_and, fiveg_by_hand(100, "and"), rtol=0, atol=1e-13)
    assert np.all((p_and == 0.015) <= (p_or == 0.015))  # "and" is the narrower outage
    with pytest.raises(ValueError, match="at most 10000 robots"):
        make_network("5g", 10_001, 0, T)


# --- shipped vectors and missing data -------------------------------------------------------

def test_shipped_vectors_equal_what_the_code_derives():
    ookla = load_shipped("ookla")
    np.testing.assert_array_equal(np.array(ookla["p"]), ookla_region_p(OOKLA))
    assert ookla["source_sha256"] == sha256_of(OOKLA) and ookla["source_file"] == OOKLA.name
    fiveg = load_shipped("5g")
    lat, thr = fiveg_link_quality(FIVEG, 100)
    np.testing.assert_array_equal(np.array(fiveg["lat"]), lat)
    np.testing.assert_array_equal(np.array(fiveg["thr"]), thr)
    np.testing.assert_array_equal(np.array(fiveg["p"]), networks.fiveg_p(lat, thr))
    assert fiveg["source_sha256"] == sha256_of(FIVEG) and fiveg["source_rows"] == 10_000
    for shipped in (ookla, fiveg):
        assert shipped["n_robots"] == 100 and len(shipped["p"]) == 100
        for key in ("formula", "generated", "command", "generator"):
            assert shipped[key]


def test_export_reproduces_the_shipped_files(tmp_path):
    paths = export_network_vectors(out_dir=tmp_path)
    assert sorted(p.name for p in paths) == ["5g.json", "ookla.json"]
    for path in paths:
        fresh, shipped = json.loads(path.read_text()), load_shipped(path.stem)
        assert {k: v for k, v in fresh.items() if k != "generated"} == \
               {k: v for k, v in shipped.items() if k != "generated"}


def test_without_csvs_n100_uses_the_shipped_vectors(tmp_path, monkeypatch):
    monkeypatch.setenv(DATA_ENV_VAR, str(tmp_path))  # an empty data folder
    for name in ("ookla", "5g"):
        for seed in (0, 3):
            net = make_network(name, 100, seed, T)
            assert net.source.endswith(f"artifacts/networks/{name}.json")
            from_csv = make_network(name, 100, seed, T, data_dir=DATA)
            np.testing.assert_array_equal(net.initial_p, from_csv.initial_p)
    # ookla's per-region rule needs only the 100 regions, so other N work too.
    np.testing.assert_array_equal(make_network("ookla", 250, 0, T).initial_p,
                                  make_network("ookla", 250, 0, T, data_dir=DATA).initial_p)
    # the paper's outage rule works from the shipped lat / thr as well.
    np.testing.assert_array_equal(
        make_network("5g", 100, 0, T, outage_rule="and").initial_p,
        make_network("5g", 100, 0, T, outage_rule="and", data_dir=DATA).initial_p)


def test_missing_data_error_names_the_file_and_the_setting(tmp_path, monkeypatch):
    with pytest.raises(NetworkDataError) as err:
        make_network("5g", 50, 0, T, data_dir=tmp_path)
    message = str(err.value)
    assert "att_5g_teleop_trace.csv" in message and str(tmp_path) in message
    assert DATA_ENV_VAR in message and "--data-dir" in message and "N = 100 only" in message
    assert isinstance(err.value, FileNotFoundError)
    # No CSV and no shipped vector: N = 100 fails too, saying both are missing.
    monkeypatch.setattr(networks, "SHIPPED_DIR", tmp_path / "nothing")
    for name, csv_name in (("5g", "att_5g_teleop_trace.csv"), ("ookla", "ookla_region_stats.csv")):
        with pytest.raises(NetworkDataError, match=f"needs {csv_name}.*missing too"):
            make_network(name, 100, 0, T, data_dir=tmp_path)
    with pytest.raises(NetworkDataError, match="needs ookla_region_stats.csv"):
        export_network_vectors(data_dir=tmp_path, out_dir=tmp_path / "out")


def test_the_default_data_folder_is_the_repositorys_own(tmp_path, monkeypatch):
    monkeypatch.delenv(DATA_ENV_VAR, raising=False)
    assert data_dir() == DATA_DIR and DATA_DIR.parts[-2:] == ("data", "networks")
    assert make_network("5g", 100, 0, T).source == str(FIVEG)
    monkeypatch.setenv(DATA_ENV_VAR, str(tmp_path))  # the variable overrides the default
    assert data_dir() == tmp_path and data_dir("/elsewhere") == Path("/elsewhere")


def test_data_files_match_their_pinned_checksums_and_the_readme():
    readme = (DATA / "README.md").read_text()
    assert sorted(networks.DATA_SHA256) == sorted([networks.OOKLA_CSV, networks.FIVEG_CSV])
    for name, digest in networks.DATA_SHA256.items():
        assert sha256_of(DATA / name) == digest
        assert name in readme and digest in readme
        assert networks.verify_data_file(DATA / name) == DATA / name


@pytest.mark.parametrize("name, csv_name", [("ookla", networks.OOKLA_CSV),
                                            ("5g", networks.FIVEG_CSV)])
def test_a_changed_data_file_is_refused_with_both_digests(tmp_path, name, csv_name):
    changed = tmp_path / csv_name
    changed.write_bytes((DATA / csv_name).read_bytes().replace(b"\n1,", b"\n1,9", 1))
    with pytest.raises(networks.DataChecksumError) as err:
        make_network(name, 100, 0, T, data_dir=tmp_path)
    message = str(err.value)
    assert str(changed) in message and networks.DATA_SHA256[csv_name] in message
    assert sha256_of(changed) in message
    if name == "ookla":  # the export checks its inputs too (ookla's comes first)
        with pytest.raises(networks.DataChecksumError):
            export_network_vectors(data_dir=tmp_path, out_dir=tmp_path / "out")


# --- seeds ---------------------------------------------------------------------------------

SEEDED = [("mixed_scarce", {}), ("changing_scarce", {}), ("gilbert_elliott", {}),
          ("5g", {}), ("ookla", {"region_order": "permuted"})]


@pytest.mark.parametrize("name, options", SEEDED)
def test_same_seed_same_vectors_other_seed_differs(name, options):
    steps = (0, 3000, 5000, 9999)
    a, b = (make_network(name, 100, 11, T, **options) for _ in range(2))
    other = make_network(name, 100, 12, T, **options)
    for t in steps:
        np.testing.assert_array_equal(a.p(t), b.p(t))
    assert any(not np.array_equal(a.p(t), other.p(t)) for t in steps)


def test_streams_are_per_network():
    # changing_scarce starts from mixed_scarce's draw; other networks use their own streams.
    assert networks.stream_tag("mixed_scarce") != networks.stream_tag("gilbert_elliott")
    assert networks.stream_tag("5g") == networks.stream_tag("5g")


# --- Bernoulli draws -------------------------------------------------------------------------

def test_connect_frequency_matches_p():
    rng = np.random.default_rng(2024)
    p = np.array([0.0, 0.015, 0.1, 0.5, 0.9, 1.0])
    draws = 40_000
    hits = np.zeros(p.shape)
    for _ in range(draws):
        hits += connect(rng, p)
    freq = hits / draws
    assert freq[0] == 0.0 and freq[-1] == 1.0
    sd = np.sqrt(p * (1 - p) / draws)
    assert np.all(np.abs(freq - p) <= 4 * sd + 1e-12)
    again = np.random.default_rng(2024)
    np.testing.assert_array_equal(connect(again, p), connect(np.random.default_rng(2024), p))
    c = connect(np.random.default_rng(0), 0.5)  # a scalar p gives one numpy bool
    assert c.shape == () and c.dtype == bool


# --- gilbert_elliott (beyond the paper) ------------------------------------------------------

def test_gilbert_elliott_stationary_law_and_bursts():
    n, steps = 200, 5000
    net = make_network("gilbert_elliott", n, 0, steps, p_good=0.95, p_bad=0.05,
                       good_to_bad=0.02, bad_to_good=0.2)
    p = np.stack([net.p(t) for t in range(steps)])
    assert set(np.unique(p)) <= {0.95, 0.05}
    good = p == 0.95
    assert good.mean() == pytest.approx(0.2 / 0.22, abs=0.01)
    # Mean length of completed bad bursts: 1 / bad_to_good = 5 steps.
    padded = np.vstack([np.ones((1, n), bool), good, np.ones((1, n), bool)])
    starts = np.count_nonzero(padded[:-1] & ~padded[1:])
    assert (~good).sum() / starts == pytest.approx(5.0, rel=0.08)
    np.testing.assert_array_equal(net.initial_p, net.p(0))


def test_gilbert_elliott_is_a_function_of_seed_and_t():
    a = make_network("gilbert_elliott", 30, 9, 400)
    b = make_network("gilbert_elliott", 30, 9, 400)
    forward = [a.p(t).copy() for t in range(400)]
    for t in reversed(range(400)):  # query order does not matter
        np.testing.assert_array_equal(b.p(t), forward[t])


def test_gilbert_elliott_cells_share_outages():
    net = make_network("gilbert_elliott", 100, 1, 2000, n_cells=10)
    chains = net.chain_of_robot
    assert np.array_equal(np.bincount(chains), np.full(10, 10))
    p = np.stack([net.p(t) for t in range(0, 2000, 7)])
    for cell in range(10):
        members = p[:, chains == cell]
        assert np.all(members == members[:, :1])
    assert len({tuple(p[:, chains == c][:, 0]) for c in range(10)}) > 1


# --- Figure 4 view and the CLI ----------------------------------------------------------------

def test_group_means():
    p = np.random.default_rng(0).random(100)
    np.testing.assert_allclose(group_means(p), p.reshape(10, 10).mean(axis=1), atol=1e-15)
    q = p[:25]
    np.testing.assert_allclose(group_means(q, 10), [g.mean() for g in np.array_split(q, 10)],
                               atol=1e-15)
    with pytest.raises(ValueError, match="n_groups"):
        group_means(q, 26)


def test_cli_show_and_export(tmp_path):
    from typer.testing import CliRunner

    from pipeline.cli import app

    runner = CliRunner()
    result = runner.invoke(app, ["networks", "show", "mixed_scarce", "--seed", "3"])
    assert result.exit_code == 0, result.output
    lines = result.output.splitlines()
    assert lines[0].startswith("network mixed_scarce: 100 robots, seed 3")
    rows = [ln for ln in lines if ln[:1].isdigit()]
    assert len(rows) == 10 and rows[0].split()[0] == "0-9"
    expected = group_means(make_network("mixed_scarce", 100, 3, T).initial_p)
    np.testing.assert_allclose([float(r.split()[1]) for r in rows], expected, atol=5e-4)

    result = runner.invoke(app, ["networks", "show", "changing_scarce", "--json",
                                 "--option", "ramp_end=0.5", "--steps", "100"])
    assert result.exit_code == 0, result.output
    shown = json.loads(result.output)
    assert list(shown["steps"]) == ["0", "20", "50", "80", "99"]
    assert shown["steps"]["50"]["min"] == 0.1 and shown["network"]["options"]["ramp_end"] == 0.5

    result = runner.invoke(app, ["networks", "show", "5g", "--robots", "50",
                                 "--data-dir", str(tmp_path)])
    assert result.exit_code == 2 and "att_5g_teleop_trace.csv" in result.output
    result = runner.invoke(app, ["networks", "show", "wifi"])
    assert result.exit_code == 2 and "valid networks" in result.output

    if OOKLA.is_file() and FIVEG.is_file():
        result = runner.invoke(app, ["networks", "export", "--out", str(tmp_path / "out")])
        assert result.exit_code == 0, result.output
        assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["5g.json", "ookla.json"]
