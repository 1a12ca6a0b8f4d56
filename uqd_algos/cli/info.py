"""``uqd tasks`` and ``uqd algorithms``: the registries as tables."""

from __future__ import annotations

import argparse

__all__ = ["algorithms_command", "tasks_command"]


def tasks_command(args: argparse.Namespace) -> int:
    """``uqd tasks``: the registered tasks and their declared specs (or the Markdown catalogue)."""
    from rich.console import Console
    from rich.table import Table

    import uqd_envs

    if args.markdown:
        print(uqd_envs.registry.catalogue_markdown(), end="")
        return 0
    table = Table(
        title="uqd_envs tasks",
        caption="noise: the noise model on the outcome or the genotype; + random sim: the "
        "simulation draws from the key too (reset noise)",
    )
    for column in ("id", "genes", "descriptor box", "qd_offset", "noise", "backends"):
        table.add_column(column)
    for task_id in uqd_envs.list_tasks():
        spec = uqd_envs.get_spec(task_id)
        low, high = spec.descriptor_bounds
        table.add_row(
            spec.id,
            str(spec.genotype_size),
            " x ".join(f"[{lo:g}, {hi:g}]" for lo, hi in zip(low, high, strict=True)),
            f"{spec.qd_offset:g}",
            type(spec.noise).__name__ + ("" if spec.deterministic_simulation else " + random sim"),
            ", ".join(spec.backends),
        )
    Console(width=max(Console().width, 130)).print(table)  # wide enough for every id
    return 0


def algorithms_command(args: argparse.Namespace) -> int:
    """``uqd algorithms``: the registered algorithms, their defaults and budgets at ``S``."""
    from rich.console import Console
    from rich.table import Table

    import uqd_algos
    from uqd_algos.external import config_record

    table = Table(title=f"uqd_algos algorithms (batch size at S = {args.sampling_size})")
    for column in ("name", "defaults", "batch", "evals / generation"):
        table.add_column(column)
    for name in uqd_algos.list_algorithms():
        config = uqd_algos.make_config(name)
        defaults = ", ".join(f"{k}={v}" for k, v in config_record(config).items())
        try:
            budget = config.budget(args.sampling_size, args.num_cells)
            batch, evals = str(budget.batch_size), str(budget.evaluations_per_generation)
        except ValueError as error:
            batch, evals = "undefined", str(error).rsplit("; ", 1)[-1]
        table.add_row(name, defaults, batch, evals)
    Console(width=max(Console().width, 120)).print(table)
    return 0
