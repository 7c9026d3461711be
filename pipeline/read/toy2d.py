"""Figure 2: the paper's 2D toy, score-based vs submodular picks over an uncertainty field.

N robots sit at random points of the unit square; an uncertainty field u(x) (a sum of
Gaussian bumps, one tall and two lower) gives each robot its u_i. Both picks come from the
project's own allocators (`workers.allocation`):

- score-based: `fe` (Fleet-EnsembleDAgger) with no threshold and no violations, i.e. the
  H most uncertain robots;
- submodular: `n_asa` with every link at p = 1 (then n-ASA and ASA coincide: plain facility
  location), alpha_U = 1 (U = u, no risk), alpha_S = 1 and no stopping threshold.

The similarity S is the cosine similarity of each robot's state features. Raw 2D positions
would make cosine similarity measure only the angle seen from the origin, so each robot's
"state" is its position lifted to Gaussian radial features on a grid (cosine similarity of
those falls off with distance like a Gaussian kernel). The title gives the coverage
f(X) = sum_i max_{j in X} S_ij u_i (`expected_coverage` with p = 1) of both sets.
"""

from __future__ import annotations

from typing import Any

import numpy as np

N_ROBOTS = 120
N_PICKS = 8
SEED = 7
FEATURE_GRID = 8  # Gaussian features on an 8 x 8 grid of centres
FEATURE_WIDTH = 0.11
# Uncertainty bumps: (centre x, centre y, height, width).
BUMPS = ((0.72, 0.70, 1.0, 0.12), (0.25, 0.30, 0.55, 0.14), (0.25, 0.80, 0.45, 0.10))


def uncertainty_field(xy: np.ndarray) -> np.ndarray:
    """u at points xy (..., 2) in [0, 1]^2: the sum of BUMPS, shape (...)."""
    xy = np.asarray(xy, dtype=np.float64)
    u = np.zeros(xy.shape[:-1])
    for cx, cy, height, width in BUMPS:
        d2 = (xy[..., 0] - cx) ** 2 + (xy[..., 1] - cy) ** 2
        u += height * np.exp(-d2 / (2.0 * width**2))
    return u


def state_features(xy: np.ndarray) -> np.ndarray:
    """Gaussian radial features (N, FEATURE_GRID**2) of positions xy (N, 2)."""
    centres = np.linspace(0.0, 1.0, FEATURE_GRID)
    cx, cy = np.meshgrid(centres, centres, indexing="xy")
    grid = np.stack([cx.ravel(), cy.ravel()], axis=1)  # (G, 2)
    d2 = ((xy[:, None, :] - grid[None, :, :]) ** 2).sum(axis=2)
    return np.exp(-d2 / (2.0 * FEATURE_WIDTH**2))


def toy_picks(n_robots: int = N_ROBOTS, n_picks: int = N_PICKS, seed: int = SEED) -> dict[str, Any]:
    """The toy's robots and both selections: {xy (N, 2), u (N,), score (k,), submodular
    (k,), coverage_score, coverage_submodular} (robot indices, coverage f(X) at p = 1)."""
    from workers.allocation import StepSignals, cosine_similarity, expected_coverage, make_policy

    rng = np.random.default_rng(seed)
    xy = rng.random((n_robots, 2))
    u = uncertainty_field(xy)
    features = state_features(xy)
    ones = np.ones(n_robots)
    signals = StepSignals(t=0, uncertainty=u, risk=np.zeros(n_robots), goal_risk=None,
                          violating=np.zeros(n_robots, dtype=bool), states=features,
                          actions=features, p_now=ones)
    held = np.zeros(n_robots, dtype=bool)
    score_policy = make_policy("fe", {"u_thresh": 0.0}, n_robots, n_picks, ones,
                               np.random.default_rng(seed), total_steps=1)
    submodular_policy = make_policy(
        "n_asa", {"u_thresh": 0.0, "r_thresh": 0.0, "t_W": 0, "threshold": 0.0,
                  "alpha_S": 1.0, "alpha_U": 1.0}, n_robots, n_picks, ones,
        np.random.default_rng(seed), total_steps=1)
    score = np.asarray(score_policy.priority_list(signals, held))[:n_picks]
    submodular = np.asarray(submodular_policy.priority_list(signals, held))[:n_picks]
    M = cosine_similarity(features) * u[:, None]  # M[i, j]: j covering i
    return {"xy": xy, "u": u, "score": score, "submodular": submodular,
            "coverage_score": expected_coverage(M, ones, score),
            "coverage_submodular": expected_coverage(M, ones, submodular)}


def toy_figure() -> Any:
    """Figure 2 on an Agg canvas."""
    from pipeline.read.plotting import new_figure

    picks = toy_picks()
    fig = new_figure(5.6, 5.6)
    ax = fig.subplots()
    grid = np.linspace(0.0, 1.0, 201)
    gx, gy = np.meshgrid(grid, grid, indexing="xy")
    field = uncertainty_field(np.stack([gx, gy], axis=-1))
    contours = ax.contourf(gx, gy, field, levels=12, cmap="Blues")
    fig.colorbar(contours, ax=ax, label="uncertainty", shrink=0.8)
    xy = picks["xy"]
    ax.scatter(xy[:, 0], xy[:, 1], s=8, color="0.35", label="robots", zorder=2)
    ax.scatter(xy[picks["score"], 0], xy[picks["score"], 1], marker="x", s=90, linewidths=2.2,
               color="#7b2f9e", label="score-based (FE)", zorder=3)
    ax.scatter(xy[picks["submodular"], 0], xy[picks["submodular"], 1], marker="+", s=160,
               linewidths=2.4, color="#f2c200", label="submodular (n-ASA, p = 1)", zorder=4)
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1)
    ax.set_aspect("equal")
    ax.set_xlabel("state dimension 1")
    ax.set_ylabel("state dimension 2")
    fig.legend(loc="outside lower center", ncols=3, fontsize=8, frameon=False)
    fig.suptitle(f"Figure 2: {len(picks['score'])} robots picked from {len(xy)}\n"
                 f"coverage f(X): score-based {picks['coverage_score']:.1f}, "
                 f"submodular {picks['coverage_submodular']:.1f}", fontsize=10)
    return fig
