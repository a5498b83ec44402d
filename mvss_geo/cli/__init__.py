"""Torch-free `mvss` subcommands (synthetic data, contact sheets, label fusion).

The `mvss` command itself lives in `adapt.cli`, next to the torch-side subcommands it also runs;
it registers these. A subcommand module defines `add_arguments(parser)` and `run(args) -> int`.
"""
from __future__ import annotations

#: subcommand -> (module, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "synth": ("mvss_geo.cli.synth", "render synthetic tabletop RGB-D scenes (GraspNet layout) with a domain gap"),
    "contact-sheet": ("mvss_geo.cli.contact_sheet", "PNG grid of a few frames of a dataset: RGB, depth, labels"),
    "fuse": ("mvss_geo.cli.fuse", "fuse per-frame segments of a video into 3D instances: per-frame labels, overlays, .ply"),
}
