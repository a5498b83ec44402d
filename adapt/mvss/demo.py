"""The `mvss demo` pipeline as a function: render, track, adapt in one pass, evaluate before/after, overlays."""
from __future__ import annotations

import time
from pathlib import Path
from typing import Callable, Optional

from adapt.checkpoint import load_segmenter
from adapt.mvss.config import AdaptConfig
from adapt.mvss.evaluate import evaluate_run, mean_ate, summarize
from adapt.mvss.report import overlay_indices, write_overlays
from adapt.mvss.trainer import adapt
from mvss_geo.io_utils import atomic_write_json


def run_demo(out_dir: Path, frames: int = 96, size: tuple[int, int] = (320, 240), scene: int = 100,
             pose: str = "posegraph", gap: int = 10, lr: Optional[float] = None, weights: Optional[str] = None,
             progress: bool = True, print_fn: Callable[[str], None] = lambda s: None) -> dict:
    """Returns {"before", "after", "supervised" (Overlap/Boundary P/R/F in %; the shipped supervised
    network's, the upper bound), "ate_m", "run", "seconds", "overlays"}.

    Overlays: RGB | ground truth | before | after, captioned, for 3 frames of the scene.
    """
    from adapt.mvss.compare import target_config
    from mvss_geo.datasets.graspnet_writer import scene_seed
    from mvss_geo.synth import render_sequence

    t0 = time.perf_counter()
    out_dir = Path(out_dir)
    print_fn(f"rendering target scene {scene}: {frames} frames at {size[0]}x{size[1]} ...")
    seq = render_sequence(target_config(frames), scene_seed(0, "target", scene), frames, size)
    seq.name = f"target-{scene:04d}"
    from adapt.checkpoint import SUPERVISED_WEIGHTS

    supervised = summarize(evaluate_run(load_segmenter(SUPERVISED_WEIGHTS), [seq])) \
        if SUPERVISED_WEIGHTS.is_file() else None
    seg = load_segmenter(weights)
    before = summarize(evaluate_run(seg, [seq]))
    before_preds = seg.segment_batch([seq[i] for i in overlay_indices(seq, 3)])
    cfg = AdaptConfig(pose=pose, gap=gap, checkpoint_every=0, **({"lr": lr} if lr is not None else {}))
    print_fn(f"adapting the pretrained network with {pose} poses on {len(seq) - gap} frame pairs ...")
    res = adapt([seq], seg, cfg, out_dir=out_dir / "run", resume=False, progress=progress,
                meta={"command": "mvss demo"})
    after = summarize(evaluate_run(seg, [seq]))
    overlays = write_overlays(seg, seq, out_dir / "overlays", 3, before=before_preds,
                              names=("before (pretrained)", "after (adapted)"))
    ate = mean_ate(res.trajectories, [seq]) if pose not in ("gt", "sfm") else (0.0 if pose == "gt" else None)
    out = {"before": before, "after": after, "supervised": supervised, "ate_m": ate, "run": res.as_dict(),
           "seconds": time.perf_counter() - t0, "overlays_dir": str(out_dir / "overlays"), "overlays": overlays,
           "scene": scene, "frames": frames, "size": list(size), "pose": pose}
    atomic_write_json(out_dir / "demo.json", out)
    return out
