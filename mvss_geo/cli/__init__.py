"""`mvss` command. Add a subcommand by writing `mvss_geo/cli/NAME.py` (with
`add_arguments(parser)` and `run(args) -> int`) and one line in COMMANDS."""
from __future__ import annotations

import sys

from mvss_geo.command_line import make_main

#: subcommand -> (module, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
}

main = make_main(
    "mvss",
    "Label-free adaptation of RGB-D object segmentation from one video (MVSS, geometric variant).",
    COMMANDS,
)

if __name__ == "__main__":
    sys.exit(main())
