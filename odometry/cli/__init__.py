"""`odometry` command. Add a subcommand by writing `odometry/cli/NAME.py` (with
`add_arguments(parser)` and `run(args) -> int`) and one line in COMMANDS."""
from __future__ import annotations

import sys

from mvss_geo.command_line import make_main

#: subcommand -> (module, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "run": ("odometry.cli.run", "track an RGB-D sequence with a pose backend and write a TUM trajectory"),
    "compare": ("odometry.cli.compare", "run several backends on one sequence: ATE/RPE/speed table, plots, JSON, Markdown"),
    "backends": ("odometry.cli.backends", "list the available pose backends"),
    "eval": ("odometry.cli.eval", "ATE/RPE of an estimated TUM trajectory against a reference (as evo_ape/evo_rpe)"),
}

main = make_main(
    "odometry",
    "Camera trajectories from RGB-D streams with geometric (and plugged-in learned) pose sources, and their evaluation.",
    COMMANDS,
)

if __name__ == "__main__":
    sys.exit(main())
