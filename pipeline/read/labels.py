"""Display names and the paper's row orders, for every table and figure.

Names come from the registries (tasks.base, workers.allocation, workers.networks); this
module only says how the paper spells and orders them. A name without a label shows as
itself, and names the paper lacks come after its own, alphabetically, so a new task,
policy or network needs no entry here (tests/test_registries.py checks that every name
here is registered).
"""

from __future__ import annotations

from collections.abc import Iterable

# The paper's orders (Tables 1 and 3): policies as its rows, tasks and networks as its columns.
PAPER_ORDER: dict[str, tuple[str, ...]] = {
    "policy": ("random", "ft", "fe", "fd", "n_fd", "n_asa", "asa"),
    "task": ("allegro_hand", "anymal", "ball_balance", "humanoid"),
    "network": ("always", "mixed_scarce", "ookla", "5g", "changing_scarce"),
}
LABELS: dict[str, dict[str, str]] = {
    "policy": {"random": "Random", "ft": "FT", "fe": "FE", "fd": "FD", "n_fd": "n-FD",
               "n_asa": "n-ASA", "asa": "ASA"},
    "task": {"allegro_hand": "Allegro Hand", "anymal": "ANYmal",
             "ball_balance": "Ball Balance", "humanoid": "Humanoid"},
    "network": {"always": "Always", "mixed_scarce": "Mixed-Scarce", "ookla": "Ookla",
                "5g": "5G", "changing_scarce": "Changing-Scarce",
                "gilbert_elliott": "Gilbert-Elliott"},
}


def label(name: str) -> str:
    """How tables and figures show a task, policy or network name."""
    for names in LABELS.values():
        if name in names:
            return names[name]
    return name


def ordered(values: Iterable[str], axis: str) -> list[str]:
    """The distinct `values` in the paper's order for `axis` (policy, task, network), the
    ones it lacks after, alphabetically."""
    preferred = PAPER_ORDER[axis]
    present = sorted(set(values))
    return [v for v in preferred if v in present] + [v for v in present if v not in preferred]
