"""`fleetpipe networks list|show|export`: inspect the connection-probability networks."""

from __future__ import annotations

import json
from pathlib import Path

import typer


def parse_options(pairs: list[str]) -> dict:
    """`key=value` strings -> dict, values read as YAML scalars (0.3, true, null, permuted)."""
    import yaml

    options = {}
    for pair in pairs:
        key, sep, value = pair.partition("=")
        if not sep or not key:
            raise typer.BadParameter(f"expected key=value, got {pair!r}", param_hint="--option")
        options[key.strip()] = yaml.safe_load(value)
    return options


def default_steps(total_steps: int, time_varying: bool) -> list[int]:
    """Steps shown when --at is not given: t = 0, plus the ramp landmarks for time-varying
    networks (0.2T, 0.5T, 0.8T, T-1)."""
    if not time_varying:
        return [0]
    marks = [0, int(0.2 * total_steps), total_steps // 2, int(0.8 * total_steps), total_steps - 1]
    return sorted(set(marks))


def summary(name: str, robots: int, seed: int, total_steps: int, data_dir: Path | None,
            steps: list[int] | None, groups: int, options: dict) -> dict:
    """Per-step group means (the paper's Figure 4 view) and mean/min/max of p."""
    from workers.networks import group_means, make_network

    network = make_network(name, robots, seed, total_steps, data_dir=data_dir, **options)
    steps = steps or default_steps(total_steps, network.time_varying)
    bounds = [(int(a[0]), int(a[-1])) for a in _index_groups(robots, groups)]
    per_step = {}
    for t in steps:
        p = network.p(t)
        per_step[int(t)] = {"groups": group_means(p, groups).tolist(), "mean": float(p.mean()),
                            "min": float(p.min()), "max": float(p.max())}
    return {"network": network.describe(), "seed": seed, "group_robots": bounds,
            "steps": per_step}


def _index_groups(robots: int, groups: int) -> list:
    import numpy as np

    return np.array_split(np.arange(robots), groups)


def format_summary(s: dict) -> str:
    net = s["network"]
    lines = [f"network {net['name']}: {net['n_robots']} robots, seed {s['seed']}, "
             f"T = {net['total_steps']} steps, source {net['source']}"]
    if net["options"]:
        lines.append("options: " + " ".join(f"{k}={v}" for k, v in net["options"].items()))
    steps = list(s["steps"])
    lines.append(f"{'robots':<12}" + "".join(f"{'t=' + str(t):>10}" for t in steps))
    for g, (lo, hi) in enumerate(s["group_robots"]):
        label = f"{lo}-{hi}" if hi > lo else f"{lo}"
        lines.append(f"{label:<12}" + "".join(f"{s['steps'][t]['groups'][g]:>10.3f}" for t in steps))
    for stat in ("mean", "min", "max"):
        lines.append(f"{stat:<12}" + "".join(f"{s['steps'][t][stat]:>10.3f}" for t in steps))
    return "\n".join(lines)


def register(app: typer.Typer, bench_app: typer.Typer, expert_app: typer.Typer) -> None:
    networks_app = typer.Typer(help="Connection-probability networks (rules.md#networks).",
                               no_args_is_help=True)
    app.add_typer(networks_app, name="networks")

    @networks_app.command("list")
    def networks_list() -> None:
        """Network names and their options with defaults."""
        from workers.networks import NETWORK_NAMES, OPTIONS

        for name in NETWORK_NAMES:
            opts = " ".join(f"{k}={v}" for k, v in OPTIONS[name].items()) or "(no options)"
            typer.echo(f"{name:<16} {opts}")

    @networks_app.command("show")
    def networks_show(
        name: str = typer.Argument(..., help="Network name (see `fleetpipe networks list`)."),
        robots: int = typer.Option(100, "--robots", help="N robots."),
        seed: int = typer.Option(0, "--seed", help="Network seed."),
        data_dir: Path | None = typer.Option(None, "--data-dir",
                                             help="Folder with the network CSVs."),
        total_steps: int = typer.Option(10_000, "--steps", help="T, steps in the run."),
        at: list[int] = typer.Option([], "--at", help="Steps to show (repeatable)."),
        groups: int = typer.Option(10, "--groups", help="Groups of consecutive robots."),
        option: list[str] = typer.Option([], "--option", help="Network option key=value."),
        json_out: bool = typer.Option(False, "--json", help="Print JSON instead of a table."),
    ) -> None:
        """Per-robot p as mean p of groups of consecutive robots (paper Figure 4)."""
        from workers.networks import NetworkDataError

        try:
            s = summary(name, robots, seed, total_steps, data_dir, list(at), groups,
                        parse_options(option))
        except (ValueError, NetworkDataError) as err:
            typer.echo(f"error: {err}", err=True)
            raise typer.Exit(2) from err
        typer.echo(json.dumps(s, indent=2) if json_out else format_summary(s))

    @networks_app.command("export")
    def networks_export(
        data_dir: Path | None = typer.Option(None, "--data-dir",
                                             help="Folder with the network CSVs."),
        out: Path | None = typer.Option(None, "--out",
                                        help="Output folder (default artifacts/networks)."),
    ) -> None:
        """Regenerate the shipped 100-robot ookla and 5g vectors with their provenance."""
        from workers.networks import NetworkDataError, export_network_vectors

        try:
            paths = export_network_vectors(data_dir=data_dir, out_dir=out)
        except (ValueError, NetworkDataError) as err:
            typer.echo(f"error: {err}", err=True)
            raise typer.Exit(2) from err
        for path in paths:
            typer.echo(str(path))
