"""`fleetpipe bench allocation`."""

from __future__ import annotations

import typer


def register(app: typer.Typer, bench_app: typer.Typer, expert_app: typer.Typer) -> None:
    @bench_app.command("allocation")
    def bench_allocation(
        robots: int = typer.Option(100, "--robots", help="N robots."),
        humans: int = typer.Option(5, "--humans", help="H humans."),
        repeat: int = typer.Option(200, "--repeat", help="Timed fleet steps per policy."),
        json_out: bool = typer.Option(False, "--json", help="Print one JSON object {policy: ms}."),
        pack: int = typer.Option(0, "--pack", min=0, help="Instead: the allocation of a pack "
                                 "of this many jobs of --config's --task (N = 100), in the "
                                 "pack's process and on --workers processes."),
        workers: str = typer.Option("0,2", "--workers", help="With --pack: process counts "
                                    "to time side by side (0: the pack's own process)."),
        config: str = typer.Option("paper", "--config", help="With --pack: the jobs' config."),
        task: str = typer.Option("ball_balance", "--task", help="With --pack: their task."),
        policies: str = typer.Option("", "--policies", help="Comma-separated policies to "
                                     "time (default: all)."),
        both_paths: bool = typer.Option(False, "--both-paths", help="ASA and n-ASA also on "
                                        "the facility path the fleet size does not default "
                                        "to (dense / sparse cells, rules.md#policy-sparse)."),
        check_exact: bool = typer.Option(False, "--check-exact", help="Also print the sparse "
                                         "path's loss of expected coverage against the "
                                         "exact dense greedy (3 steps, all H free)."),
        reference: str = typer.Option("", "--reference", help="A checkout of the authors' "
                                      "reference implementation (git clone https://github."
                                      "com/UTAustin-SwarmLab/Fleet-Supervisor-Allocation): "
                                      "time its allocation beside ours, per policy, for "
                                      "each N of --sizes with H = N / 20."),
        sizes: str = typer.Option("100,300,1000,3000,10000", "--sizes", help="With "
                                  "--reference: the robot counts N."),
        cap: float = typer.Option(10.0, "--cap", help="With --reference: seconds; a "
                                  "reference policy stops at its first decision step "
                                  "longer than this."),
        reference_steps: int = typer.Option(10, "--reference-steps", help="With "
                                            "--reference: decision steps timed for both."),
    ) -> None:
        """Milliseconds per fleet step of every allocation policy (median over repeats), or
        with --pack, of a pack's allocation on worker processes against its own, or with
        --reference, ours beside the authors' reference implementation."""
        import json

        from pipeline.bench.allocation import run, time_pack_allocation
        from pipeline.bench.options import OptionError, config_tasks, int_list, process_counts

        if not pack:
            from workers.allocation import POLICIES

            chosen = tuple(p.strip() for p in policies.split(",") if p.strip())
            unknown = sorted(set(chosen) - set(POLICIES))
            if unknown:
                raise typer.BadParameter(f"unknown policies {unknown}; valid: "
                                         f"{', '.join(POLICIES)}", param_hint="--policies")
            if reference:
                from pipeline.bench.allocation import run_reference
                from pipeline.bench.reference import ReferenceError

                try:
                    robot_counts = tuple(int_list(sizes, "--sizes"))
                    run_reference(reference, sizes=robot_counts, repeat=repeat,
                                  reference_steps=reference_steps, cap_s=cap,
                                  json_out=json_out, policies=chosen or None)
                except (OptionError, ReferenceError) as e:
                    raise typer.BadParameter(str(e), param_hint=e.option) from None
                return
            run(robots=robots, humans=humans, repeat=repeat, json_out=json_out,
                policies=chosen or None, both_paths=both_paths, check_exact=check_exact)
            return
        try:
            tasks = config_tasks(config, task)
            counts = process_counts(workers, "--workers")
        except OptionError as e:
            raise typer.BadParameter(str(e), param_hint=e.option) from None
        if len(tasks) != 1:
            raise typer.BadParameter("--pack times one task's jobs", param_hint="--task")
        task_name = tasks[0]
        result = time_pack_allocation(config, task_name, pack, counts, repeat)
        if json_out:
            print(json.dumps(result))
            return
        base = result.get(0)
        for w, r in result.items():
            ratio = f", {base['median_ms'] / r['median_ms']:.2f}x the pack's own" if base and w else ""
            print(f"{pack} {task_name} jobs, allocation on {w or 'no'} worker processes: "
                  f"{r['median_ms']:.2f} ms per step (median; mean {r['mean_ms']:.2f}){ratio}")
