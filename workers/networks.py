"""Networks: the connection probability p_i(t) of every robot, and Bernoulli connection draws.

rules.md#networks, read literally; the reading chosen for every open point is stated where the
network is built. Entry point:

    network = make_network(name, n_robots, seed, total_steps, data_dir=None, **options)
    network.initial_p          # (N,) float64, p at t = 0
    network.p(t)               # (N,) float64, p at step t in [0, total_steps)
    connect(rng, network.p(t)[j])   # C_j ~ Bernoulli(p_j) with a seeded numpy Generator

Every network draws its per-seed randomness from its own stream
`default_rng([stream_tag(name), seed])`, so a network's draw does not depend on other parts of
the job. `changing_scarce` uses the `mixed_scarce` stream: for the same seed it starts from
exactly the `mixed_scarce` vector.

The two data-driven networks read `ookla_region_stats.csv` and `att_5g_teleop_trace.csv` from
the data folder (`data_dir` argument, else $FLEETPIPE_DATA_DIR, else the repository's own
`data/networks/`: `tasks.paths.data_dir`). Each file is checked against its SHA-256 in
`DATA_SHA256` before it is read (`verify_data_file`; `data/networks/README.md` gives the files'
sources, licences and columns), so every N is derived from the same bytes. The 100-robot
vectors this module derives from them, before any per-seed permutation, also ship in
`artifacts/networks/{ookla,5g}.json` with their provenance (`export_network_vectors`, CLI
`fleetpipe networks export`): only a data folder overridden to one without the CSVs falls back
on them (then `ookla` works for any N and `5g` for N = 100 only).

Beyond the paper: `gilbert_elliott`, bursty two-state links (optionally shared per cell, for
correlated outages).
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import json
import math
import os
import zlib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from tasks.paths import ARTIFACTS, DATA_ENV_VAR
from tasks.paths import data_dir as resolve_data_dir

OOKLA_CSV = "ookla_region_stats.csv"
FIVEG_CSV = "att_5g_teleop_trace.csv"
SHIPPED_DIR = ARTIFACTS / "networks"
SHIPPED_ROBOTS = 100  # the shipped 5g vector is derived for this many robots (groups)

# rules.md#networks constants.
OOKLA_FLOOR = 0.5  # p = 0.5 + 0.5 * minmax(log(1 + download))
FIVEG_BASE, FIVEG_SLOPE = 0.48, 0.52  # p = 0.48 + 0.52 * thr
FIVEG_OUTAGE_P = 0.015
FIVEG_LAT_LIMIT, FIVEG_THR_LIMIT = 0.6, 0.4  # outage: lat > 0.6 or thr < 0.4

FORMULAS = {
    "ookla": "p_region = 0.5 + 0.5 * minmax(log(1 + avg_d_kbps)) over the regions of "
             f"{OOKLA_CSV}, in region-number order",
    "5g": f"rows of {FIVEG_CSV} split into N consecutive groups (numpy.array_split), each "
          "column averaged per group; lat = minmax(mean 'upload' time); thr = "
          "minmax(log(1 + mean 'upload-throughput')); p = 0.48 + 0.52 * thr, and p = 0.015 "
          "where lat > 0.6 or thr < 0.4; in group order (before the per-seed shuffle)",
}


# SHA-256 of the network data files as the repository ships them (data/networks/README.md).
DATA_SHA256: dict[str, str] = {
    OOKLA_CSV: "3d4493b911bca6e60d2a90533231770960800616a1f9f3e79642eb90e8018db7",
    FIVEG_CSV: "6e244d9fcd2a37eb9ae3e5fc0e407923368c02a0b434900bc0b3232cb6d39e3b",
}


class NetworkDataError(FileNotFoundError):
    """A data-driven network needs a CSV that is not in the data folder."""


class DataChecksumError(ValueError):
    """A network data file's bytes differ from the ones the repository ships."""


_VERIFIED: dict[tuple[str, int, int], str] = {}  # (path, size, mtime_ns) -> digest checked


def verify_data_file(path: str | os.PathLike) -> Path:
    """Check the network data file `path` (named like a key of `DATA_SHA256`) against its
    pinned SHA-256 and return it; raise `DataChecksumError` naming the file, the expected
    and the actual digest. A file already checked unchanged (same size and mtime) is not
    hashed again."""
    path = Path(path)
    expected = DATA_SHA256.get(path.name)
    if expected is None:
        raise ValueError(f"{path}: not a known network data file ({', '.join(DATA_SHA256)})")
    stat = path.stat()
    key = (str(path.resolve()), stat.st_size, stat.st_mtime_ns)
    if _VERIFIED.get(key) != expected:
        actual = sha256_of(path)
        if actual != expected:
            raise DataChecksumError(
                f"network data file {path} has SHA-256 {actual}, expected {expected} (the "
                f"copy in data/networks/, see its README.md); restore that file or point "
                f"--data-dir / ${DATA_ENV_VAR} at a folder holding it")
        _VERIFIED[key] = actual
    return path


class Network:
    """Connection probabilities of N robots over a run of `total_steps` steps.

    `initial_p` (N,) float64 is p at t = 0 (what n_fd and the ASA estimate start from).
    `p(t)` returns the (N,) float64 probabilities at step t; the returned array is read-only
    and may be shared between calls (copy it to modify it). `source` says where the vector
    came from (`code`, a CSV path, or a shipped artifact).
    """

    time_varying = False

    def __init__(self, name: str, initial_p: np.ndarray, total_steps: int,
                 options: dict[str, Any], source: str = "code") -> None:
        self.name = name
        self.total_steps = int(total_steps)
        self.options = dict(options)
        self.source = source
        self.initial_p = _frozen(initial_p)
        self.n_robots = int(self.initial_p.shape[0])

    def p(self, t: int) -> np.ndarray:
        """(N,) connection probabilities at step t (0 <= t < total_steps)."""
        self._check_step(t)
        return self.initial_p

    def describe(self) -> dict[str, Any]:
        """Plain-dict description for job summaries."""
        return {"name": self.name, "n_robots": self.n_robots, "total_steps": self.total_steps,
                "options": self.options, "source": self.source,
                "time_varying": self.time_varying,
                "initial_mean_p": float(self.initial_p.mean())}

    def _check_step(self, t: int) -> None:
        if not (0 <= t < self.total_steps) or int(t) != t:
            raise ValueError(f"network {self.name!r}: step t={t!r} outside 0..{self.total_steps - 1}")


class RampNetwork(Network):
    """p(t) = (1 - f(t)) * p_from + f(t) * p_to with f(t) = clip((t - s) / (e - s), 0, 1),
    s and e in steps (floats, as the reference computes ramp_start * T)."""

    time_varying = True

    def __init__(self, name: str, p_from: np.ndarray, p_to: np.ndarray, total_steps: int,
                 ramp_start_step: float, ramp_end_step: float, options: dict[str, Any]) -> None:
        super().__init__(name, p_from, total_steps, options)
        self.p_to = _frozen(p_to)
        self.ramp_start_step = float(ramp_start_step)
        self.ramp_end_step = float(ramp_end_step)

    def ramp_fraction(self, t: int) -> float:
        """f(t) in [0, 1]: 0 up to the ramp start, 1 from the ramp end on."""
        f = (t - self.ramp_start_step) / (self.ramp_end_step - self.ramp_start_step)
        return min(1.0, max(0.0, f))

    def p(self, t: int) -> np.ndarray:
        self._check_step(t)
        f = self.ramp_fraction(t)
        if f == 0.0:
            return self.initial_p
        if f == 1.0:
            return self.p_to
        # The convex combination hits both end values exactly (no 0.9 - 0.8 round-off).
        out = (1.0 - f) * self.initial_p + f * self.p_to
        out.flags.writeable = False
        return out


class MarkovNetwork(Network):
    """Two-state (good/bad) links: p(t) = p_good where the link's state at t is good, else
    p_bad. `good (T, C) bool` holds the precomputed state of every chain (C chains), and
    `chain_of_robot (N,) int` maps each robot to its chain, so p(t) is a pure function of t."""

    time_varying = True

    def __init__(self, name: str, good: np.ndarray, chain_of_robot: np.ndarray,
                 p_good: float, p_bad: float, total_steps: int, options: dict[str, Any]) -> None:
        self.good = good
        self.good.flags.writeable = False
        self.chain_of_robot = chain_of_robot
        self.p_good, self.p_bad = float(p_good), float(p_bad)
        super().__init__(name, self._p_at(0), total_steps, options)

    def _p_at(self, t: int) -> np.ndarray:
        return np.where(self.good[t, self.chain_of_robot], self.p_good, self.p_bad)

    def p(self, t: int) -> np.ndarray:
        self._check_step(t)
        out = self._p_at(t)
        out.flags.writeable = False
        return out


def connect(rng: np.random.Generator, p: np.ndarray | float) -> np.ndarray:
    """Draw C ~ Bernoulli(p) elementwise: a bool array shaped like p (a numpy bool for a
    scalar p). p = 1 always connects and p = 0 never does. p must lie in [0, 1] (networks
    guarantee it; not rechecked here because this runs once per connection attempt)."""
    return rng.random(np.shape(p)) < p


def stream_tag(name: str) -> int:
    """Fixed 32-bit tag of a network's random stream (independent of Python's hash seed)."""
    return zlib.crc32(f"fleetpipe.networks.{name}".encode())


def group_means(p: np.ndarray, n_groups: int = 10) -> np.ndarray:
    """Mean p of `n_groups` consecutive groups of robots (numpy.array_split sizes): the paper's
    Figure 4 view (100 robots -> 10 groups of 10). Returns (n_groups,) float64."""
    p = np.asarray(p, dtype=np.float64)
    sizes = _split_sizes(p.shape[0], n_groups, what="robots")
    starts = np.concatenate(([0], np.cumsum(sizes)[:-1]))
    return np.add.reduceat(p, starts) / sizes


def make_network(name: str, n_robots: int, seed: int, total_steps: int,
                 data_dir: str | os.PathLike | None = None, **options: Any) -> Network:
    """Build network `name` for `n_robots` robots, seed `seed` (int >= 0) and a run of
    `total_steps` steps, through its `REGISTRY` entry. `options` override the entry's option
    defaults; `data_dir` overrides the data folder for `ookla` and `5g`."""
    info = network_info(name)  # an unknown name is an error, never another network
    if isinstance(n_robots, bool) or int(n_robots) != n_robots or n_robots < 1:
        raise ValueError(f"n_robots must be a positive integer, got {n_robots!r}")
    if isinstance(total_steps, bool) or int(total_steps) != total_steps or total_steps < 1:
        raise ValueError(f"total_steps must be a positive integer, got {total_steps!r}")
    if isinstance(seed, bool) or int(seed) != seed or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    unknown = sorted(set(options) - set(info.options))
    if unknown:
        valid = ", ".join(info.options) or "(none)"
        raise ValueError(f"unknown option(s) {unknown} for network {name!r}; valid options: {valid}")
    rng = np.random.default_rng([stream_tag(info.stream or name), int(seed)])
    return info.build(int(n_robots), rng, int(total_steps), {**info.options, **options},
                      data_dir)


# --- always / mixed_scarce / changing_scarce -------------------------------------------------

def _mixed_scarce_p(n: int, rng: np.random.Generator, opts: dict[str, Any]) -> np.ndarray:
    """mixed_scarce: exactly round(high_fraction * N) robots, chosen by a seeded permutation,
    at p_high; the rest at p_low (defaults 70% at 0.9, 30% at 0.1)."""
    high_fraction = _probability(opts, "high_fraction", "mixed_scarce")
    p_high = _probability(opts, "p_high", "mixed_scarce")
    p_low = _probability(opts, "p_low", "mixed_scarce")
    n_high = int(round(high_fraction * n))
    high = np.zeros(n, dtype=bool)
    high[rng.permutation(n)[:n_high]] = True
    return np.where(high, p_high, p_low)


def _changing_scarce(n: int, rng: np.random.Generator, steps: int,
                     opts: dict[str, Any]) -> RampNetwork:
    """changing_scarce: starts as mixed_scarce (same draw for the same seed); between
    ramp_start * T and ramp_end * T (fractions of the run, defaults 0.2 and 0.8 as in the
    reference) the p_high group falls linearly to p_low and the p_low group rises to p_high;
    constant before and after. The ramp ends are real-valued steps (not rounded)."""
    p_from = _mixed_scarce_p(n, rng, opts)
    p_high, p_low = float(opts["p_high"]), float(opts["p_low"])
    p_to = np.where(p_from == p_high, p_low, p_high) if p_high != p_low else p_from.copy()
    start, end = float(opts["ramp_start"]), float(opts["ramp_end"])
    if not (0.0 <= start < end <= 1.0):
        raise ValueError("changing_scarce needs 0 <= ramp_start < ramp_end <= 1 (fractions of "
                         f"total_steps), got ramp_start={start!r}, ramp_end={end!r}")
    return RampNetwork("changing_scarce", p_from, p_to, steps, start * steps, end * steps, opts)


# --- ookla ------------------------------------------------------------------------------------

def ookla_region_p(csv_path: str | os.PathLike) -> np.ndarray:
    """Per-region p from the Ookla region table, (R,) float64 in region-number order:
    p = 0.5 + 0.5 * minmax(log(1 + avg_d_kbps)), min-max over all R regions (R = 100)."""
    import pandas as pd

    table = pd.read_csv(csv_path)
    _require_columns(table, ("region number", "avg_d_kbps"), csv_path)
    table = table.sort_values("region number", kind="stable")
    regions = table["region number"].to_numpy()
    if not np.array_equal(regions, np.arange(len(regions))):
        raise ValueError(f"{csv_path}: 'region number' must be 0..{len(regions) - 1}, each once")
    download = table["avg_d_kbps"].to_numpy(dtype=np.float64)
    return OOKLA_FLOOR + (1.0 - OOKLA_FLOOR) * _minmax(_log_one_plus(download), f"{csv_path} download")


def _ookla(n: int, rng: np.random.Generator, steps: int, opts: dict[str, Any],
           folder: Path) -> Network:
    """ookla: robot i takes region i (`region_order: index`, the default:
    rules.md#network-ookla states no shuffle for ookla and the reference assigns robot i to
    region i, so for N = 100 the vector is the same for every seed). With `region_order:
    permuted` robots take regions through a seeded permutation. Rule for N != 100 (the
    per-region p is always min-maxed over all 100 regions, so the 100-region vector suffices
    and no CSV is needed for any N):
    - index: robot i takes region i mod 100 (N < 100: the first N regions; N > 100: the
      regions repeat in order);
    - permuted: the concatenation of ceil(N / 100) independent seeded permutations of the 100
      regions, cut to N (N <= 100: N distinct random regions; N > 100: every region used
      floor(N/100) or ceil(N/100) times).
    With N < 100 the extremes 0.5 and 1 need not be among the robots."""
    order = opts["region_order"]
    if order not in ("index", "permuted"):
        raise ValueError(f"ookla option region_order must be 'index' or 'permuted', got {order!r}")
    path = folder / OOKLA_CSV
    if path.is_file():
        region_p, source = ookla_region_p(verify_data_file(path)), str(path)
    else:
        shipped = load_shipped("ookla", missing_hint=_missing_message("ookla", n, folder, OOKLA_CSV))
        region_p, source = np.asarray(shipped["p"], dtype=np.float64), _shipped_path("ookla")
    n_regions = region_p.shape[0]
    if order == "index":
        region_of_robot = np.arange(n) % n_regions
    else:
        blocks = -(-n // n_regions)
        region_of_robot = np.argsort(rng.random((blocks, n_regions)), axis=1).ravel()[:n]
    return Network("ookla", region_p[region_of_robot], steps, opts, source=str(source))


# --- 5g ---------------------------------------------------------------------------------------

def fiveg_link_quality(csv_path: str | os.PathLike, n_groups: int) -> tuple[np.ndarray, np.ndarray]:
    """(lat, thr), each (n_groups,) float64 in [0, 1], from the 5G trace: its rows split into
    n_groups consecutive groups (numpy.array_split sizes), each column averaged per group,
    lat = minmax(mean upload time 'upload'), thr = minmax(log(1 + mean 'upload-throughput')).
    Reading: average first, then take the log of the group mean (the order of
    rules.md#network-5g)."""
    import pandas as pd

    table = pd.read_csv(csv_path, usecols=lambda c: c in ("upload", "upload-throughput"))
    _require_columns(table, ("upload", "upload-throughput"), csv_path)
    rows = len(table)
    if n_groups > rows:
        raise ValueError(f"5g splits the {rows} rows of {csv_path} into one group per robot, so "
                         f"it supports at most {rows} robots; got n_robots={n_groups}")
    sizes = _split_sizes(rows, n_groups, what="trace rows")
    starts = np.concatenate(([0], np.cumsum(sizes)[:-1]))
    upload_time = np.add.reduceat(table["upload"].to_numpy(np.float64), starts) / sizes
    throughput = np.add.reduceat(table["upload-throughput"].to_numpy(np.float64), starts) / sizes
    lat = _minmax(upload_time, f"{csv_path} upload time")
    thr = _minmax(_log_one_plus(throughput), f"{csv_path} upload throughput")
    return lat, thr


def fiveg_p(lat: np.ndarray, thr: np.ndarray, outage_rule: str = "or") -> np.ndarray:
    """p = 0.48 + 0.52 * thr, and p = 0.015 in outage. `outage_rule: or`
    (rules.md#network-5g, default): outage where lat > 0.6 or thr < 0.4; `and` (the paper's
    appendix A.7 wording): where lat > 0.6 and thr < 0.4."""
    if outage_rule == "or":
        outage = (lat > FIVEG_LAT_LIMIT) | (thr < FIVEG_THR_LIMIT)
    elif outage_rule == "and":
        outage = (lat > FIVEG_LAT_LIMIT) & (thr < FIVEG_THR_LIMIT)
    else:
        raise ValueError(f"5g option outage_rule must be 'or' or 'and', got {outage_rule!r}")
    return np.where(outage, FIVEG_OUTAGE_P, FIVEG_BASE + FIVEG_SLOPE * thr)


def _fiveg(n: int, rng: np.random.Generator, steps: int, opts: dict[str, Any],
           folder: Path) -> Network:
    """5g: per-group p (`fiveg_link_quality`, `fiveg_p`), then robot i takes group
    perm[i] for a seeded permutation perm (`shuffle: true`, the default, the "shuffle per
    seed" of rules.md#network-5g); `shuffle: false` keeps group order. Any N <= 10,000 works
    from the CSV; without it only N = 100 works, from the shipped lat/thr vectors."""
    path = folder / FIVEG_CSV
    if path.is_file():
        (lat, thr), source = fiveg_link_quality(verify_data_file(path), n), str(path)
    elif n == SHIPPED_ROBOTS:
        shipped = load_shipped("5g", missing_hint=_missing_message("5g", n, folder, FIVEG_CSV))
        lat = np.asarray(shipped["lat"], dtype=np.float64)
        thr = np.asarray(shipped["thr"], dtype=np.float64)
        source = _shipped_path("5g")
    else:
        raise NetworkDataError(_missing_message("5g", n, folder, FIVEG_CSV))
    group_p = fiveg_p(lat, thr, opts["outage_rule"])
    if not isinstance(opts["shuffle"], bool):
        raise ValueError(f"5g option shuffle must be true or false, got {opts['shuffle']!r}")
    p = group_p[rng.permutation(n)] if opts["shuffle"] else group_p
    return Network("5g", p, steps, opts, source=str(source))


# --- gilbert_elliott (beyond the paper) ------------------------------------------------------

def _gilbert_elliott(n: int, rng: np.random.Generator, steps: int,
                     opts: dict[str, Any]) -> MarkovNetwork:
    """gilbert_elliott: each link is a two-state Markov chain, good (p = p_good) or bad
    (p = p_bad). Per step a good link turns bad with probability good_to_bad and a bad link
    recovers with probability bad_to_good (mean bad burst 1 / bad_to_good steps); chains start
    from the stationary law, P(good) = bad_to_good / (good_to_bad + bad_to_good). All T states
    are drawn at construction, in step order, so p(t) is a function of (seed, t) only.
    `n_cells: null` gives every robot its own chain; `n_cells: K` puts the robots into K cells
    (a seeded permutation, sizes differing by at most one) sharing one chain per cell:
    correlated outages. initial_p is p(0)."""
    p_good = _probability(opts, "p_good", "gilbert_elliott")
    p_bad = _probability(opts, "p_bad", "gilbert_elliott")
    g2b = _probability(opts, "good_to_bad", "gilbert_elliott")
    b2g = _probability(opts, "bad_to_good", "gilbert_elliott")
    if g2b + b2g == 0.0:
        raise ValueError("gilbert_elliott needs good_to_bad + bad_to_good > 0")
    n_cells = opts["n_cells"]
    if n_cells is None:
        chains, chain_of_robot = n, np.arange(n)
    else:
        if isinstance(n_cells, bool) or int(n_cells) != n_cells or not 1 <= n_cells <= n:
            raise ValueError(f"gilbert_elliott option n_cells must be null or an integer in "
                             f"1..{n}, got {n_cells!r}")
        chains = int(n_cells)
        chain_of_robot = rng.permutation(n) % chains
    good = np.empty((steps, chains), dtype=bool)
    good[0] = rng.random(chains) < b2g / (g2b + b2g)
    for t in range(1, steps):  # a loop over time (vectorised over chains): Markov order
        u = rng.random(chains)
        good[t] = np.where(good[t - 1], u >= g2b, u < b2g)
    return MarkovNetwork("gilbert_elliott", good, chain_of_robot, p_good, p_bad, steps, opts)


# --- shipped vectors and their provenance ------------------------------------------------------

def _shipped_path(name: str) -> Path:
    return SHIPPED_DIR / f"{name}.json"


def load_shipped(name: str, missing_hint: str | None = None) -> dict[str, Any]:
    """The shipped artifact of `ookla` or `5g` (dict with p, provenance; 5g also lat, thr)."""
    path = _shipped_path(name)
    if not path.is_file():
        raise NetworkDataError(missing_hint or f"shipped network vector {path} is missing; "
                               "regenerate it with `fleetpipe networks export`")
    with open(path, encoding="utf-8") as f:
        return json.load(f)


def _missing_message(name: str, n: int, folder: Path, csv_name: str) -> str:
    shipped = _shipped_path(name)
    covered = ("any N" if name == "ookla" else f"N = {SHIPPED_ROBOTS} only")
    return (f"network {name!r} with {n} robots needs {csv_name}, which is not in the data "
            f"folder {folder} (set it with the data_dir argument / --data-dir, or the "
            f"environment variable {DATA_ENV_VAR}; default the repository's data/networks/). "
            f"The shipped vector {shipped} covers {covered}"
            + ("" if shipped.is_file() else ", and it is missing too") + ".")


def sha256_of(path: str | os.PathLike) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            digest.update(chunk)
    return digest.hexdigest()


def export_network_vectors(data_dir: str | os.PathLike | None = None,
                           out_dir: str | os.PathLike | None = None,
                           command: str = "fleetpipe networks export") -> list[Path]:
    """Derive the 100-robot vectors of `ookla` and `5g` from the CSVs and write
    `<out_dir>/ookla.json` and `<out_dir>/5g.json` (default artifacts/networks/) atomically,
    with provenance: source file, its sha256 and row count, the formula, the UTC date and the
    generating command. Vectors are in region / group order (before any per-seed permutation).
    Floats are written with Python's repr, so they read back bit for bit."""
    import pandas as pd

    from tasks.atomic import write_json_atomic

    folder = resolve_data_dir(data_dir)
    out = Path(out_dir) if out_dir is not None else SHIPPED_DIR
    for csv_name, name in ((OOKLA_CSV, "ookla"), (FIVEG_CSV, "5g")):
        if not (folder / csv_name).is_file():
            raise NetworkDataError(f"exporting network {name!r} needs {csv_name} in the data "
                                   f"folder {folder} (--data-dir or ${DATA_ENV_VAR})")
        verify_data_file(folder / csv_name)
    today = _dt.datetime.now(_dt.UTC).date().isoformat()

    def provenance(name: str, csv_name: str, rows: int) -> dict[str, Any]:
        return {"network": name, "n_robots": SHIPPED_ROBOTS, "source_file": csv_name,
                "source_sha256": sha256_of(folder / csv_name), "source_rows": rows,
                "formula": FORMULAS[name], "generated": today, "command": command,
                "generator": "workers.networks.export_network_vectors"}

    ookla_p = ookla_region_p(folder / OOKLA_CSV)
    ookla = {**provenance("ookla", OOKLA_CSV, len(ookla_p)),
             "order": "region number 0..99 (robot i takes region i unless region_order: permuted)",
             "p": ookla_p.tolist()}
    lat, thr = fiveg_link_quality(folder / FIVEG_CSV, SHIPPED_ROBOTS)
    rows = len(pd.read_csv(folder / FIVEG_CSV, usecols=["upload"]))
    fiveg = {**provenance("5g", FIVEG_CSV, rows),
             "order": "consecutive row groups 0..99 (robots take them by a seeded permutation)",
             "p": fiveg_p(lat, thr, "or").tolist(), "lat": lat.tolist(), "thr": thr.tolist()}
    return [write_json_atomic(ookla, out / "ookla.json"), write_json_atomic(fiveg, out / "5g.json")]


# --- helpers ----------------------------------------------------------------------------------

def _frozen(p: np.ndarray) -> np.ndarray:
    p = np.array(p, dtype=np.float64)  # a private copy
    if p.ndim != 1 or not np.all((p >= 0.0) & (p <= 1.0)):
        raise ValueError("connection probabilities must be a 1-D array in [0, 1]")
    p.flags.writeable = False
    return p


def _probability(opts: dict[str, Any], key: str, network: str) -> float:
    value = opts[key]
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0.0 <= value <= 1.0:
        raise ValueError(f"{network} option {key} must be a number in [0, 1], got {value!r}")
    return float(value)


def _log_one_plus(x: np.ndarray) -> np.ndarray:
    """log(1 + x) elementwise through the C library's scalar log (Python's `math.log`), not
    numpy's SIMD loops: numpy picks its log1p kernel by CPU (AVX-512 or AVX2), and their last
    bits differ (2 of ookla's 100 regions by 1 ulp), while these vectors feed seeded draws and
    must be the same bits on every CPU. These bits equal the shipped vectors'."""
    return np.array([math.log(1.0 + v) for v in np.asarray(x, dtype=np.float64).tolist()],
                    dtype=np.float64)


def _minmax(x: np.ndarray, what: str) -> np.ndarray:
    lo, hi = x.min(), x.max()
    if not (np.isfinite(lo) and np.isfinite(hi)) or hi == lo:
        raise ValueError(f"cannot min-max normalise {what}: range [{lo}, {hi}]")
    return (x - lo) / (hi - lo)


def _split_sizes(total: int, n_groups: int, what: str) -> np.ndarray:
    """numpy.array_split group sizes: the first total % n_groups groups get one more."""
    if int(n_groups) != n_groups or not 1 <= n_groups <= total:
        raise ValueError(f"need 1 <= n_groups <= {total} {what}, got n_groups={n_groups!r}")
    q, r = divmod(total, int(n_groups))
    return np.where(np.arange(n_groups) < r, q + 1, q)


def _require_columns(table: Any, columns: tuple[str, ...], path: Any) -> None:
    missing = [c for c in columns if c not in table.columns]
    if missing:
        raise ValueError(f"{path} lacks columns {missing}; it has {list(table.columns)}")


# --- the registry ---------------------------------------------------------------------------

def _always(n: int, rng: np.random.Generator, steps: int, opts: dict[str, Any],
            data_dir: str | os.PathLike | None) -> Network:
    """always: every link connects (p = 1)."""
    return Network("always", np.ones(n), steps, opts)


def _mixed_scarce(n: int, rng: np.random.Generator, steps: int, opts: dict[str, Any],
                  data_dir: str | os.PathLike | None) -> Network:
    """mixed_scarce: a constant p vector (`_mixed_scarce_p`)."""
    return Network("mixed_scarce", _mixed_scarce_p(n, rng, opts), steps, opts)


@dataclass(frozen=True)
class NetworkInfo:
    """A network's name, option defaults and builder.

    build(n_robots, rng, total_steps, options (defaults filled), data_dir) -> Network, with
    rng = default_rng([stream_tag(stream or name), seed]); `stream` names another network
    whose random stream this one shares (changing_scarce starts from mixed_scarce's draw)."""

    name: str
    options: dict[str, Any]
    build: Callable[..., Network]
    stream: str | None = None


# The one list of networks: options with their defaults (rules.md#networks and the reference)
# and the builder each name dispatches to.
REGISTRY: dict[str, NetworkInfo] = {info.name: info for info in (
    NetworkInfo("always", {}, _always),
    NetworkInfo("mixed_scarce", {"high_fraction": 0.7, "p_high": 0.9, "p_low": 0.1},
                _mixed_scarce),
    NetworkInfo("changing_scarce", {"high_fraction": 0.7, "p_high": 0.9, "p_low": 0.1,
                                    "ramp_start": 0.2, "ramp_end": 0.8},
                lambda n, rng, steps, opts, data_dir: _changing_scarce(n, rng, steps, opts),
                stream="mixed_scarce"),
    NetworkInfo("ookla", {"region_order": "index"},
                lambda n, rng, steps, opts, data_dir: _ookla(n, rng, steps, opts,
                                                             resolve_data_dir(data_dir))),
    NetworkInfo("5g", {"outage_rule": "or", "shuffle": True},
                lambda n, rng, steps, opts, data_dir: _fiveg(n, rng, steps, opts,
                                                             resolve_data_dir(data_dir))),
    NetworkInfo("gilbert_elliott", {"p_good": 0.9, "p_bad": 0.1, "good_to_bad": 0.01,
                                    "bad_to_good": 0.1, "n_cells": None},
                lambda n, rng, steps, opts, data_dir: _gilbert_elliott(n, rng, steps, opts)),
)}
OPTIONS: dict[str, dict[str, Any]] = {name: info.options for name, info in REGISTRY.items()}
NETWORK_NAMES: tuple[str, ...] = tuple(REGISTRY)


def network_info(name: str) -> NetworkInfo:
    """The registry entry of network `name`; ValueError naming the valid ones otherwise."""
    if name not in REGISTRY:
        raise ValueError(f"unknown network {name!r}; valid networks: {', '.join(NETWORK_NAMES)}")
    return REGISTRY[name]


__all__ = [
    "NETWORK_NAMES", "OPTIONS", "REGISTRY", "NetworkInfo", "network_info", "Network", "RampNetwork", "MarkovNetwork", "NetworkDataError",
    "make_network", "connect", "group_means", "ookla_region_p", "fiveg_link_quality", "fiveg_p",
    "export_network_vectors", "load_shipped", "stream_tag", "sha256_of", "DATA_SHA256",
    "DataChecksumError", "verify_data_file",
]
