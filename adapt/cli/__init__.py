"""The `mvss` command. Add a subcommand by writing `adapt/cli/NAME.py` (torch side) or
`mvss_geo/cli/NAME.py` (torch-free), with `add_arguments(parser)` and `run(args) -> int`, and one
line in the COMMANDS of that package. Modules import torch only inside `run`, so `--help` stays fast."""
from __future__ import annotations

import sys

from mvss_geo.cli import COMMANDS as CORE_COMMANDS
from mvss_geo.command_line import make_main

#: subcommand -> (module, one-line help); the torch-free ones come from mvss_geo.cli
COMMANDS: dict[str, tuple[str, str]] = {
    "pretrain": ("adapt.cli.pretrain", "train the segmentation network with labels (pretraining, supervised upper bound)"),
    "segment": ("adapt.cli.segment", "label every frame of an RGB-D sequence (network or geometric segmenter)"),
    "eval-seg": ("adapt.cli.eval_seg", "Overlap/Boundary P/R/F of a segmenter on a split of a labelled dataset"),
    "synth": CORE_COMMANDS["synth"],
    "contact-sheet": CORE_COMMANDS["contact-sheet"],
    "train-pose": ("adapt.cli.train_pose", "unsupervised pretraining of the SfMLearner pose network (L_pose)"),
    "pose-curve": ("adapt.cli.pose_curve", "ATE of the learned pose against the number of training frames (paper Fig. 4)"),
    "export-pose": ("adapt.cli.export_pose", "small float16 inference copy of a pose checkpoint (for adapt/weights)"),
    "adapt": ("adapt.cli.adapt", "adapt a segmentation network to RGB-D sequences without labels (one MVSS pass)"),
    "compare": ("adapt.cli.compare", "paper Table I/II on the synthetic target benchmark: report with plots"),
    "demo": ("adapt.cli.demo", "render a synthetic scene, track it, adapt the shipped network, print F before/after"),
    "consistency": ("adapt.cli.consistency", "label-free multi-view consistency score of a network on sequences"),
    **{name: spec for name, spec in CORE_COMMANDS.items() if name not in ("synth", "contact-sheet")},
}

main = make_main(
    "mvss",
    "Label-free adaptation of RGB-D object segmentation from one video (MVSS, geometric variant).",
    COMMANDS,
)

if __name__ == "__main__":
    sys.exit(main())
