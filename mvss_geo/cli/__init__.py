"""`mvss` command. Add a subcommand by writing `mvss_geo/cli/NAME.py` (with
`add_arguments(parser)` and `run(args) -> int`) and one line in COMMANDS."""
from __future__ import annotations

import sys

from mvss_geo.command_line import make_main

#: subcommand -> (module, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "pretrain": ("mvss_geo.cli.pretrain", "train the segmentation network with labels (pretraining, supervised upper bound)"),
    "segment": ("mvss_geo.cli.segment", "label every frame of an RGB-D sequence (network or geometric segmenter)"),
    "eval-seg": ("mvss_geo.cli.eval_seg", "Overlap/Boundary P/R/F of a segmenter on a split of a labelled dataset"),
    "synth": ("mvss_geo.cli.synth", "render synthetic tabletop RGB-D scenes (GraspNet layout) with a domain gap"),
    "contact-sheet": ("mvss_geo.cli.contact_sheet", "PNG grid of a few frames of a dataset: RGB, depth, labels"),
    "train-pose": ("mvss_geo.cli.train_pose", "unsupervised pretraining of the SfMLearner pose network (L_pose)"),
    "pose-curve": ("mvss_geo.cli.pose_curve", "ATE of the learned pose against the number of training frames (paper Fig. 4)"),
    "export-pose": ("mvss_geo.cli.export_pose", "small float16 inference copy of a pose checkpoint (for adapt/weights)"),
    "adapt": ("mvss_geo.cli.adapt", "adapt a segmentation network to RGB-D sequences without labels (one MVSS pass)"),
    "compare": ("mvss_geo.cli.compare", "paper Table I/II on the synthetic target benchmark: report with plots"),
    "demo": ("mvss_geo.cli.demo", "render a synthetic scene, track it, adapt the shipped network, print F before/after"),
    "consistency": ("mvss_geo.cli.consistency", "label-free multi-view consistency score of a network on sequences"),
    "fuse": ("mvss_geo.cli.fuse", "fuse per-frame segments of a video into 3D instances: per-frame labels, overlays, .ply"),
}

main = make_main(
    "mvss",
    "Label-free adaptation of RGB-D object segmentation from one video (MVSS, geometric variant).",
    COMMANDS,
)

if __name__ == "__main__":
    sys.exit(main())
