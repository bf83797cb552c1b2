"""``rlff-capture plan CONFIG [--out DIR | --png FILE]``: validate, print poses and duration,
plot.

Nothing moves and nothing is created but the plot, written next to the config (or into
``--out``, or to ``--png``), never into ``session.output_dir``."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from rich.console import Console

from acquisition.config import load_config
from acquisition.exitcodes import EXIT_OK, console
from acquisition.plan import plot_plan, print_plan

COMMAND = "plan"


def add_parser(sub: Any) -> None:
    p = sub.add_parser(COMMAND, help="validate a config, print poses and duration, plot")
    p.add_argument("config", type=Path)
    p.add_argument("--png", type=Path, help="where to write the path plot")
    p.add_argument("--out", type=Path, help="folder for the path plot (must exist; default: "
                   "the config's folder)")


def run(args: argparse.Namespace) -> int:
    config = load_config(args.config)
    print_plan(config, Console())
    folder = args.out or Path(args.config).resolve().parent
    png = args.png or Path(folder) / f"{config.session.name}_plan.png"
    plot_plan(config, png)
    console.print(f"path plot: {png}")
    return EXIT_OK
