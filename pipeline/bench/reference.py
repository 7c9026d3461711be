"""`fleetpipe bench allocation --reference DIR`: the authors' allocation code beside ours.

The reference implementation (https://github.com/UTAustin-SwarmLab/Fleet-Supervisor-Allocation,
cloned by the user; nothing of it is copied into this repository) keeps one class per
policy in `iflb/allocations/`, each with an `allocate` method. Only those modules are
imported, from the user's checkout, under a package name of our own, so that the
checkout's `iflb/__init__.py`, its agents and its Isaac Gym / torch imports never run (the
allocation modules need only numpy and heapq; no stubs are needed).

Our policy -> the reference's class (module in iflb/allocations/, its settings from our
`configs/policies/<task>.yaml` section): random -> RandomAllocation, fd -> CURAllocation
(order "CUR"), fe -> CURAllocation (order "UC", no warm-up), ft -> TDAllocation, n_fd ->
NCURAllocation (order "NCUR"), n_asa -> NASAAllocation, asa -> ASAAllocation.

For every decision step the bench records (untimed) the fleet state our policy saw after
the keep rule: the signals, which robots the kept humans hold, their timers, the blocked
humans and the robots in hard reset. The reference is then fed that state, step by step,
in the form its driver builds (`allocation_metrics`, an (N, H) assignment matrix, the
held-robot vector of its sequential ASA, the link probabilities). What a reference step
times: its `allocate` call (for ASA one call per free human, as its driver does, with a
link draw after each pick) and, for ASA and n-ASA, the two (N, N) cosine-similarity
matrices its agent computes with scikit-learn's `cosine_similarity` (ours builds its
similarities inside the timed step too). Building the input dict is not timed.
"""

from __future__ import annotations

import contextlib
import importlib
import inspect
import signal
import subprocess
import sys
import time
import types
import zlib
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

REFERENCE_URL = "https://github.com/UTAustin-SwarmLab/Fleet-Supervisor-Allocation"
ALLOCATIONS = Path("iflb") / "allocations"
# Our policy -> (module in iflb/allocations/, class).
REFERENCE_CLASSES = {
    "random": ("random_allocation", "RandomAllocation"),
    "fd": ("CUR_allocation", "CURAllocation"),
    "fe": ("CUR_allocation", "CURAllocation"),
    "ft": ("TD_allocation", "TDAllocation"),
    "n_fd": ("NCUR_allocation", "NCURAllocation"),
    "n_asa": ("NASA_allocation", "NASAAllocation"),
    "asa": ("ASA_allocation", "ASAAllocation"),
}
# Positional parameters of `allocate` after self (the sequential ASA takes the attempt
# lists and the held-robot vector as well).
ALLOCATE_ARITY = {"asa": 5}
DEFAULT_ARITY = 2
# n-ASA keeps one (N,) vector per link outcome of its picks: refused when the worst case,
# 2^(k+1) vectors for k picks, would pass this many bytes.
ENUMERATION_BYTES = 2 * 2**30
# Peak (N, N) float64 arrays alive at once in one ASA / n-ASA call (two similarities, their
# weighted sum, M, the violation eye and the temporaries of M +- alpha_K eye and M * held),
# counted from the reference's code; a size is refused above half the available memory.
NN_ARRAYS = 8


class ReferenceError(ValueError):
    """The reference checkout cannot be used; `option` names the command-line field."""

    def __init__(self, message: str, option: str = "--reference") -> None:
        super().__init__(message)
        self.option = option


class CapExceeded(Exception):
    """A reference step ran past the time cap (raised from a SIGALRM handler)."""


def checkout_commit(directory: str | Path) -> str | None:
    """The checkout's `git rev-parse --short HEAD`, or None (not a git checkout, no git)."""
    try:
        out = subprocess.run(["git", "-C", str(directory), "rev-parse", "--short", "HEAD"],
                             capture_output=True, text=True, timeout=10, check=False)
    except (OSError, subprocess.SubprocessError):
        return None
    return (out.stdout.strip() or None) if out.returncode == 0 else None


def load_reference(directory: str | Path, policies: list[str]) -> dict[str, type]:
    """The reference's allocation class of each policy in `policies`, imported from
    `directory`/iflb/allocations/ without running the checkout's package `__init__` files.
    ReferenceError (what is missing or broken, and where) when a directory, module, class
    or `allocate` method is missing, fails to import or has the wrong parameters."""
    root = Path(directory).expanduser()
    if not root.is_dir():
        raise ReferenceError(f"{str(directory)!r} is not a directory; clone {REFERENCE_URL} "
                             f"and pass the clone's path")
    folder = root / ALLOCATIONS
    if not folder.is_dir():
        raise ReferenceError(f"{str(root)!r} has no {ALLOCATIONS}/ folder: not a checkout of "
                             f"{REFERENCE_URL}")
    package = f"_fleetpipe_reference_{zlib.crc32(str(folder.resolve()).encode()):08x}"
    for key in [k for k in sys.modules if k == package or k.startswith(f"{package}.")]:
        del sys.modules[key]  # each load reads the checkout's files afresh
    importlib.invalidate_caches()
    module = types.ModuleType(package)
    module.__path__ = [str(folder)]
    module.__package__ = package
    sys.modules[package] = module
    classes: dict[str, type] = {}
    for name in policies:
        if name not in REFERENCE_CLASSES:
            raise ReferenceError(f"policy {name!r} has no counterpart in the reference",
                                 "--policies")
        module_name, class_name = REFERENCE_CLASSES[name]
        where = f"{ALLOCATIONS}/{module_name}.py"
        if not (folder / f"{module_name}.py").is_file():
            raise ReferenceError(f"{str(root)!r}: {where} is missing (needed for {name})")
        try:
            module = importlib.import_module(f"{package}.{module_name}")
        except Exception as e:  # noqa: BLE001 - any failure of their module is reported
            raise ReferenceError(f"{where} failed to import: {type(e).__name__}: {e}") from None
        cls = getattr(module, class_name, None)
        allocate = getattr(cls, "allocate", None)
        if not isinstance(cls, type) or not callable(allocate):
            raise ReferenceError(f"{where} has no class {class_name} with an allocate method "
                                 f"(needed for {name})")
        params = [p for p in inspect.signature(allocate).parameters.values()
                  if p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD)][1:]
        want = ALLOCATE_ARITY.get(name, DEFAULT_ARITY)
        if len(params) != want:
            raise ReferenceError(f"{where}: {class_name}.allocate takes "
                                 f"{len(params)} arguments after self "
                                 f"({', '.join(p.name for p in params)}), expected {want}")
        classes[name] = cls
    return classes


def reference_settings(name: str, hyper: dict) -> dict:
    """The reference's `allocation_cfg` for our policy `name` with our hyperparameters
    `hyper` (one section of configs/policies/<task>.yaml): same thresholds, weights, warm-up
    t_W (steps), budget (human-steps) and stopping threshold."""
    if name == "random":
        return dict(free_humans=True, action_budget=hyper["budget"], std_dev=hyper["std_frac"],
                    constraints=True)
    if name in ("fd", "n_fd"):
        cfg = dict(order="CUR", cv_thresh=1.0, risk_thresh=hyper["r_thresh"],
                   uncertainty_thresh=hyper["u_thresh"], free_humans=True,
                   warmup_penalty=hyper["t_W"])
        if name == "n_fd":
            cfg.update(order="NCUR", connection_thresh=hyper["p_thresh"])
        return cfg
    if name == "fe":  # (u, c, random), no warm-up; r is not in the order
        return dict(order="UC", cv_thresh=1.0, risk_thresh=1.0,
                    uncertainty_thresh=hyper["u_thresh"], free_humans=True, warmup_penalty=0)
    if name == "ft":
        return dict(alpha_weight=hyper["alpha"], combined_alpha_thresh=hyper["thresh"],
                    eps=hyper["eps"], free_humans=True)
    if name in ("asa", "n_asa"):
        return dict(state_similarity_ratio=hyper["alpha_S"], uncertainty_ratio=hyper["alpha_U"],
                    uncertainty_thresh=hyper["u_thresh"], risk_thresh=hyper["r_thresh"],
                    warmup_penalty=hyper["t_W"], constraint_alpha=hyper["alpha_K"],
                    marginal_increase_threshold=hyper["threshold"])
    raise ReferenceError(f"policy {name!r} has no counterpart in the reference", "--policies")


@dataclass
class FleetState:
    """What our policy saw at one decision step, after the keep rule: `signals`
    (StepSignals), `held` (H,) robot of each kept human or -1, `timer` (H,) steps on it,
    `blocked` (H,) remaining blocked steps, `in_hard_reset` (N,) bool, `free` humans free."""

    signals: object
    held: np.ndarray
    timer: np.ndarray
    blocked: np.ndarray
    in_hard_reset: np.ndarray
    free: int


@dataclass
class ReferenceStep:
    """One reference decision step: `ms` wall time (None: not run), `similarity_ms` of it
    spent on the similarity matrices, `picks` robots it chose, `status` "ok", "cap" (ran
    past the cap: `ms` is the time when it was stopped), "refused" or "error" (`why`)."""

    ms: float | None
    similarity_ms: float = 0.0
    picks: list[int] = field(default_factory=list)
    status: str = "ok"
    why: str = ""


def available_bytes() -> int | None:
    """MemAvailable from /proc/meminfo in bytes, or None where there is none."""
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return None


@contextlib.contextmanager
def time_cap(seconds: float) -> Iterator[None]:
    """Raise CapExceeded inside the block once it has run `seconds` of wall time (SIGALRM;
    the reference's loops are Python, so the signal lands between its numpy calls). Outside
    the main thread, or without SIGALRM, no cap is set (the caller checks afterwards)."""
    def on_alarm(signum, frame):  # noqa: ANN001 - signal handler signature
        raise CapExceeded

    try:
        previous = signal.signal(signal.SIGALRM, on_alarm)
    except (ValueError, AttributeError):
        yield
        return
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)


class ReferenceRunner:
    """One reference policy for N robots and H humans, fed our fleet states one decision
    step at a time (`step`). Its link draws use `p` (N,) with their own generator; numpy's
    global generator (which the reference's tie-breaks use) is seeded with `seed`.
    history_steps: FT's running statistics are filled with that many past steps of the
    bench's signals first (the reference keeps every value it has seen and recomputes mean
    and std over all of them each step), so its cost is that of a run at t = history_steps."""

    def __init__(self, name: str, cls: type, hyper: dict, n: int, h: int, p: np.ndarray,
                 total_steps: int, t_T: int, seed: int, history_steps: int = 0,
                 history: list[dict[str, np.ndarray]] | None = None) -> None:
        self.name, self.n, self.h, self.t_T = name, n, h, t_T
        self.p = np.asarray(p, dtype=np.float64)
        settings = types.SimpleNamespace(**reference_settings(name, hyper))
        self.exp_cfg = types.SimpleNamespace(num_envs=n, num_humans=h, num_steps=total_steps,
                                             min_int_time=t_T, agent="IL",
                                             allocation_cfg=settings)
        self.network = types.SimpleNamespace(connection_probability=self.p.copy())
        np.random.seed(seed)
        self.link = np.random.default_rng(seed + 7)
        self.policy = cls(self.exp_cfg, self.network)
        if name == "ft" and history_steps and history:
            # Python floats repeated by reference: the values of a run, 8 bytes a slot.
            for attr, key in (("risk_data", "goal_risk"), ("novelty_data", "uncertainty")):
                data = getattr(self.policy, attr, None)
                if isinstance(data, list):
                    per_snap = [snap[key].tolist() for snap in history]
                    reps, extra = divmod(history_steps, len(per_snap))
                    data.extend([v for snap in per_snap for v in snap] * reps)
                    for snap in per_snap[:extra]:
                        data.extend(snap)
        self._cosine: Callable | None = None
        if name in ("asa", "n_asa"):
            try:
                from sklearn.metrics.pairwise import cosine_similarity
            except ImportError:
                raise ReferenceError("the reference's ASA / n-ASA take (N, N) similarity "
                                     "matrices that its agent builds with scikit-learn's "
                                     "cosine_similarity: pip install scikit-learn") from None
            self._cosine = cosine_similarity

    def inputs(self, state: FleetState) -> tuple[dict, np.ndarray]:
        """The reference's `allocation_metrics` for `state` and its held-robot vector
        (N,) float (1 = held by a kept human). Kept humans' timers are clipped below t_T so
        that the reference's own keep test keeps the same humans."""
        s = state.signals
        holding = state.held >= 0
        assignments = np.zeros((self.n, self.h))
        assignments[state.held[holding], np.flatnonzero(holding)] = 1.0
        timers = np.where(holding, np.minimum(state.timer, max(self.t_T - 1, 0)), 0)
        metrics = dict(
            constraint_violation=np.asarray(s.violating, dtype=bool).copy(),
            uncertainty=np.asarray(s.uncertainty, dtype=np.float64).copy(),
            risk=np.asarray(s.risk, dtype=np.float64).reshape(-1, 1).copy(),
            assignments=assignments, human_timers=timers,
            blocked_humans=state.blocked.copy(), blocked_envs=state.in_hard_reset.copy(),
            time=int(s.t))
        if s.goal_risk is not None:
            metrics["td_risk"] = np.asarray(s.goal_risk, dtype=np.float64).copy()
        prev = np.zeros(self.n)
        prev[state.held[holding]] = 1.0
        return metrics, prev

    def refusal(self, state: FleetState) -> str | None:
        """Why this step cannot run (memory), or None."""
        free_memory = available_bytes()
        if self.name in ("asa", "n_asa") and free_memory is not None:
            need = NN_ARRAYS * 8 * self.n**2
            if need > free_memory / 2:
                return (f"needs about {need / 2**30:.1f} GiB for its (N, N) float64 "
                        f"matrices, {free_memory / 2**30:.1f} GiB available")
        if self.name == "n_asa":
            picks = self.h - int(np.count_nonzero(state.held >= 0))
            need = 2.0 ** (picks + 1) * self.n * 8
            if need > ENUMERATION_BYTES:
                return (f"enumerates the 2^k link outcomes of its k picks: k = {picks} humans "
                        f"to place means up to 2^{picks + 1} vectors of N floats "
                        f"({need / 2**30:.3g} GiB)")
        return None

    def step(self, state: FleetState, cap_s: float) -> ReferenceStep:
        """Run the reference on `state` (one decision step), stopped after `cap_s` s."""
        why = self.refusal(state)
        if why is not None:
            return ReferenceStep(None, status="refused", why=why)
        metrics, prev = self.inputs(state)
        picks: list[int] = []
        similarity = 0.0
        start = time.perf_counter()
        try:
            with time_cap(cap_s):
                if self._cosine is not None:
                    metrics["state_similarity"] = self._cosine(np.asarray(state.signals.states))
                    metrics["action_similarity"] = self._cosine(
                        np.asarray(state.signals.actions))
                    similarity = time.perf_counter() - start
                if self.name == "asa":
                    self._sequential(metrics, prev, state.free, picks)
                else:
                    out = self.policy.allocate(metrics, self.network)
                    picks = [int(j) for j in (out if out is not None else [])]
        except CapExceeded:
            return ReferenceStep(1e3 * (time.perf_counter() - start), 1e3 * similarity, picks,
                                 "cap", f"stopped at the {cap_s:g} s cap")
        except Exception as e:  # noqa: BLE001 - the reference's failure is reported, not raised
            return ReferenceStep(None, status="error", why=f"{type(e).__name__}: {e}")
        elapsed = time.perf_counter() - start
        status = "cap" if elapsed > cap_s else "ok"
        return ReferenceStep(1e3 * elapsed, 1e3 * similarity, picks, status,
                             f"took past the {cap_s:g} s cap" if status == "cap" else "")

    def _sequential(self, metrics: dict, prev: np.ndarray, free: int, picks: list[int],
                    connect: Callable[[int], bool] | None = None) -> None:
        """The reference driver's sequential ASA: one `allocate` per free human until it
        returns None, each pick followed by its link draw (`connect`, default Bernoulli(p))."""
        done: list[int] = []
        failed: list[int] = []
        for _ in range(free):
            j = self.policy.allocate(metrics, self.network, done, failed, prev)
            if j is None:
                break
            j = int(j)
            picks.append(j)
            self.policy.network_connection_probabilities[j] = self.p[j]
            ok = connect(j) if connect is not None else self.link.random() < self.p[j]
            (done if ok else failed).append(j)

    def picks_all_free(self, signals: object) -> list[int]:
        """The robots it picks with all H humans free, nothing held, every attempt
        connecting (ASA) or its list (n-ASA): for the agreement check."""
        state = FleetState(signals, np.full(self.h, -1), np.zeros(self.h, dtype=np.int64),
                           np.zeros(self.h, dtype=np.int64), np.zeros(self.n, dtype=bool),
                           self.h)
        metrics, prev = self.inputs(state)
        metrics["state_similarity"] = self._cosine(np.asarray(signals.states))
        metrics["action_similarity"] = self._cosine(np.asarray(signals.actions))
        if self.name == "asa":
            picks: list[int] = []
            self._sequential(metrics, prev, self.h, picks, connect=lambda j: True)
            return picks
        return [int(j) for j in self.policy.allocate(metrics, self.network)]


def median_ms(values: list[float]) -> float | None:
    """Median of `values` (ms), None when empty."""
    return float(np.median(values)) if values else None
