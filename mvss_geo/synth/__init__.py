"""Synthetic tabletop RGB-D generator with a controllable domain gap.

    from mvss_geo.synth import SynthConfig, render_scene, render_pretrain_view
    cfg = SynthConfig.for_domain("target")       # or "clutter", "pretrain"; knobs: cfg.replace(textures=False, ...)
    frames = render_scene(cfg, seed=7, frames=32, size=(320, 240))   # list[RGBDFrame] with labels, T_world_cam
    view = render_pretrain_view(SynthConfig.for_domain("pretrain"), seed=3, size=(320, 240))

Writing GraspNet-layout datasets: mvss_geo.datasets.graspnet_writer.write_dataset.
"""
from mvss_geo.synth.camera import camera_path, intrinsics, look_at
from mvss_geo.synth.config import (ALL_FAMILIES, CLUTTER_FAMILIES, DOMAINS, PRETRAIN_FAMILIES, TARGET_FAMILIES,
                                   SynthConfig)
from mvss_geo.synth.renderer import (Render, SceneRenderer, frame_rng, render_pretrain_view, render_scene,
                                     render_scene_iter, render_sequence)
from mvss_geo.synth.scene import Scene, sample_scene

__all__ = [
    "SynthConfig", "DOMAINS", "ALL_FAMILIES", "PRETRAIN_FAMILIES", "TARGET_FAMILIES", "CLUTTER_FAMILIES",
    "Scene", "sample_scene",
    "SceneRenderer", "Render", "render_scene", "render_scene_iter", "render_sequence", "render_pretrain_view",
    "frame_rng", "camera_path", "intrinsics", "look_at",
]
