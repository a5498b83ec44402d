"""`odometry` command. Add a subcommand by writing `odometry/cli/NAME.py` (with
`add_arguments(parser)` and `run(args) -> int`) and one line in COMMANDS."""
from __future__ import annotations

import sys

from mvss_geo.command_line import make_main

#: subcommand -> (module, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "eval": ("odometry.cli.eval", "ATE/RPE of an estimated TUM trajectory against a reference (as evo_ape/evo_rpe)"),
}

main = make_main(
    "odometry",
    "Camera trajectories from RGB-D streams with geometric (and plugged-in learned) pose sources, and their evaluation.",
    COMMANDS,
)

if __name__ == "__main__":
    sys.exit(main())
