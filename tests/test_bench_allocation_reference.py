"""`fleetpipe bench allocation --reference DIR` against a fake reference checkout (classes
with the reference's names and `allocate` signatures, written to tmp_path), and against the
real one when FLEETPIPE_REFERENCE_DIR points at a clone of
https://github.com/UTAustin-SwarmLab/Fleet-Supervisor-Allocation."""

from __future__ import annotations

import json
import os
import textwrap
from pathlib import Path

import pytest
from typer.testing import CliRunner

from pipeline.bench.allocation import AGREEMENT_SNAPSHOTS, T0, run_reference
from pipeline.bench.reference import REFERENCE_CLASSES, ReferenceError, load_reference
from pipeline.cli import app

BASE = """
import numpy as np
from pathlib import Path

LOG = Path(__file__).parent / "calls.log"


class Allocation:
    def __init__(self, exp_cfg, network):
        self.exp_cfg = exp_cfg
        self.cfg = exp_cfg.allocation_cfg
        self.network_connection_probabilities = np.copy(network.connection_probability)

    def log(self, text):
        with LOG.open("a") as fh:
            fh.write(text + "\\n")
"""

LIST_CLASS = """
import time
from .base_allocation import Allocation


class {cls}(Allocation):
    SLEEP = {sleep}

    def allocate(self, allocation_metrics, network):
        self.log("{cls} " + str(len(allocation_metrics["uncertainty"])) + " "
                 + str(len(getattr(self, "risk_data", []))))
        time.sleep(self.SLEEP)
        return list(range(self.exp_cfg.num_envs))
"""

TD_INIT = """
    def __init__(self, exp_cfg, network):
        super().__init__(exp_cfg, network)
        self.risk_data = []
        self.novelty_data = []
"""

ASA_CLASS = """
import time
from .base_allocation import Allocation


class ASAAllocation(Allocation):
    SLEEP = {sleep}

    def allocate(self, allocation_metrics, network, successfull_allocations,
                 failed_allocations, prev_allocations):
        assert allocation_metrics["state_similarity"].shape == (self.exp_cfg.num_envs,) * 2
        self.log("ASAAllocation")
        time.sleep(self.SLEEP)
        taken = set(successfull_allocations) | set(failed_allocations)
        for j in range(self.exp_cfg.num_envs):
            if j not in taken and prev_allocations[j] == 0:
                return j
        return None
"""


def fake_reference(root: Path, sleep: dict[str, float] | None = None,
                   skip: str | None = None) -> Path:
    """A fake checkout: iflb/allocations/ with every reference class (`skip`: one module
    written without its class); `sleep`: seconds each class's allocate sleeps."""
    sleep = sleep or {}
    folder = root / "iflb" / "allocations"
    folder.mkdir(parents=True)
    (root / "iflb" / "__init__.py").write_text("raise ImportError('the package must not run')\n")
    (folder / "__init__.py").write_text("raise ImportError('the package must not run')\n")
    (folder / "base_allocation.py").write_text(BASE)
    for module, cls in set(REFERENCE_CLASSES.values()):
        if module == skip:
            text = "X = 1\n"
        elif cls == "ASAAllocation":
            text = ASA_CLASS.format(sleep=sleep.get(cls, 0.0))
        else:
            text = LIST_CLASS.format(cls=cls, sleep=sleep.get(cls, 0.0))
            if cls == "TDAllocation":
                text += TD_INIT
        (folder / f"{module}.py").write_text(textwrap.dedent(text))
    return root


def calls(root: Path) -> list[str]:
    log = root / "iflb" / "allocations" / "calls.log"
    return log.read_text().splitlines() if log.exists() else []


def test_the_bench_calls_and_times_every_reference_class_beside_ours(tmp_path, capsys):
    root = fake_reference(tmp_path / "ref")
    result = run_reference(root, sizes=(40,), repeat=30, reference_steps=3, json_out=True)
    assert json.loads(capsys.readouterr().out) == json.loads(json.dumps(result))
    rows = {r["policy"]: r for r in result["rows"]}
    assert set(rows) == set(REFERENCE_CLASSES)
    for name, r in rows.items():
        assert (r["N"], r["H"], r["status"], r["steps"]) == (40, 2, "ok", 3), (name, r)
        assert r["ours_ms"] > 0 and r["reference_ms"] > 0
        assert r["ratio"] == pytest.approx(r["reference_ms"] / r["ours_ms"])
    assert rows["asa"]["similarity_ms"] > 0  # the (N, N) similarities are in its step
    log = calls(root)
    # One call per step for the list policies (fd and fe share CURAllocation), ASA one
    # per free human; FT's history holds T0 steps of 40 robots before its first call. n-ASA
    # also runs once per snapshot and setting of the agreement check.
    assert sum(line.startswith("CURAllocation 40") for line in log) == 6
    assert sum(line.startswith("NASAAllocation 40") for line in log) == 3 + 2 * AGREEMENT_SNAPSHOTS
    assert sum(line == "ASAAllocation" for line in log) >= 3
    assert [line for line in log if line.startswith("TDAllocation")][0] == \
        f"TDAllocation 40 {T0 * 40}"
    # ASA / n-ASA picks compared with ours (the fake picks robots 0, 1, ...).
    assert {a["policy"] for a in result["agreement"]} == {"asa", "n_asa"}
    assert all(0 <= a["timed"] <= 1 for a in result["agreement"])


def test_a_reference_step_past_the_cap_stops_that_policy_for_larger_fleets(tmp_path):
    root = fake_reference(tmp_path / "ref", sleep={"CURAllocation": 0.5, "ASAAllocation": 0.5})
    result = run_reference(root, sizes=(20, 40), repeat=20, reference_steps=3, cap_s=0.1,
                           json_out=True, policies=("fd", "asa", "random"))
    rows = {(r["N"], r["policy"]): r for r in result["rows"]}
    for name in ("fd", "asa"):
        first, second = rows[(20, name)], rows[(40, name)]
        assert first["status"] == "cap" and first["steps"] == 0
        assert 100 <= first["reference_ms"] < 450  # stopped at the cap, not after the sleep
        assert second["status"] == "not run" and "N = 20" in second["why"]
        assert second["ours_ms"] > 0  # ours is still timed
    assert rows[(40, "random")]["status"] == "ok"
    assert sum(line == "ASAAllocation" for line in calls(root)) == 1


def test_n_asa_steps_it_cannot_enumerate_are_refused_not_run(tmp_path, monkeypatch):
    import pipeline.bench.reference as reference

    monkeypatch.setattr(reference, "ENUMERATION_BYTES", 64)
    root = fake_reference(tmp_path / "ref")
    result = run_reference(root, sizes=(40,), repeat=20, reference_steps=2, json_out=True,
                           policies=("n_asa",))
    (row,) = result["rows"]
    assert row["status"] == "refused" and "2^" in row["why"] and row["reference_ms"] is None
    assert not any(line.startswith("NASAAllocation") for line in calls(root))


def test_a_missing_or_broken_reference_is_named_before_any_timing(tmp_path):
    with pytest.raises(ReferenceError, match="is not a directory; clone https://github.com/"):
        load_reference(tmp_path / "nowhere", ["asa"])
    with pytest.raises(ReferenceError, match="has no iflb/allocations/ folder"):
        load_reference(tmp_path, ["asa"])
    root = fake_reference(tmp_path / "no_asa", skip="ASA_allocation")
    with pytest.raises(ReferenceError, match="ASA_allocation.py has no class ASAAllocation"):
        load_reference(root, ["fd", "asa"])
    assert load_reference(root, ["fd"])["fd"].__name__ == "CURAllocation"
    (root / "iflb" / "allocations" / "TD_allocation.py").write_text("import isaacgym\n")
    with pytest.raises(ReferenceError, match="TD_allocation.py failed to import: "
                                             "ModuleNotFoundError"):
        load_reference(root, ["ft"])
    (root / "iflb" / "allocations" / "ASA_allocation.py").write_text(
        "class ASAAllocation:\n    def allocate(self, allocation_metrics, network):\n"
        "        return None\n")
    with pytest.raises(ReferenceError, match="takes 2 arguments after self .* expected 5"):
        load_reference(root, ["asa"])
    (root / "iflb" / "allocations" / "NCUR_allocation.py").unlink()
    with pytest.raises(ReferenceError, match="NCUR_allocation.py is missing"):
        load_reference(root, ["n_fd"])


@pytest.mark.parametrize("case", ["missing_dir", "missing_class"])
def test_the_cli_reports_a_bad_reference_on_its_option_without_a_traceback(tmp_path, case):
    root = tmp_path / "nowhere"
    if case == "missing_class":
        root = fake_reference(tmp_path / "ref", skip="ASA_allocation")
    result = CliRunner().invoke(app, ["bench", "allocation", "--reference", str(root),
                                      "--sizes", "20", "--policies", "asa"],
                                env={"COLUMNS": "250"})
    assert result.exit_code == 2, result.output
    assert "--reference" in result.output and "Traceback" not in result.output
    assert ("not a directory" if case == "missing_dir" else "ASAAllocation") in result.output


def test_the_cli_prints_the_side_by_side_table(tmp_path):
    root = fake_reference(tmp_path / "ref")
    result = CliRunner().invoke(app, ["bench", "allocation", "--reference", str(root),
                                      "--sizes", "20", "--policies", "fd,asa", "--repeat", "20",
                                      "--reference-steps", "2"], env={"COLUMNS": "250"})
    assert result.exit_code == 0, result.output
    assert "reference ms" in result.output and "ratio" in result.output
    assert "agreement N=20 H=1 asa" in result.output


@pytest.mark.skipif(not os.environ.get("FLEETPIPE_REFERENCE_DIR"),
                    reason="FLEETPIPE_REFERENCE_DIR (a clone of the reference) is not set")
def test_the_real_reference_runs_at_n_100_and_its_asa_picks_ours():
    result = run_reference(os.environ["FLEETPIPE_REFERENCE_DIR"], sizes=(100,), repeat=40,
                           reference_steps=3, json_out=True)
    assert all(r["status"] == "ok" and r["reference_ms"] > 0 for r in result["rows"])
    shares = {a["policy"]: a for a in result["agreement"]}
    assert shares["asa"]["timed"] >= 0.8 and shares["n_asa"]["timed"] >= 0.8
