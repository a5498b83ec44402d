"""Frame preparation shared by the geometric backends: downsampling (K moves with
the pixels), depth clipping and cached Open3D conversions."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional
import numpy as np

from mvss_geo.frame import RGBDFrame
from mvss_geo.geometry import scale_intrinsics
from mvss_geo.resize import resize_rgb


def downsample_frame(rgb: np.ndarray, depth_m: np.ndarray, K: np.ndarray, factor: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Shrink colour and depth by an integer `factor` with pixel-centre-consistent K.

    Colour is area-averaged; depth is the mean of the valid pixels of each
    factor x factor block, dropped where the block straddles a depth edge
    (spread > 2 cm + 2 %), so no foreground/background mixtures appear. Blocks with
    some invalid pixels are kept (sparse sensors such as the tote sample's have
    few complete blocks).

    Returns:
        rgb (h x w x 3 uint8), depth_m (h x w float32), K (3x3) of the smaller images.
    """
    if factor == 1:
        return rgb, depth_m, K
    h, w = depth_m.shape
    hs, ws = h // factor, w // factor
    d = np.asarray(depth_m[: hs * factor, : ws * factor], dtype=np.float32)
    # elementwise over the factor**2 strided sub-images: ~10x faster than reductions over a
    # (hs, f, ws, f) reshape (which dominated the 320x240 front end's preprocessing)
    inf = np.float32(np.inf)
    s = n = dmax = dmin = None
    for i in range(factor):
        for j in range(factor):
            b = d[i::factor, j::factor]
            v = b > 0
            bm = np.where(v, b, inf)
            if s is None:
                s, n, dmax, dmin = b.copy(), v.astype(np.int32), b.copy(), bm
            else:
                s += b
                n += v
                np.maximum(dmax, b, out=dmax)
                np.minimum(dmin, bm, out=dmin)
    out = np.where(n > 0, s / np.maximum(n, 1), np.float32(0.0)).astype(np.float32)
    out[(dmax - dmin) > np.float32(0.02) + np.float32(0.02) * dmax] = 0.0
    rgb_s = resize_rgb(rgb[: hs * factor, : ws * factor], (ws, hs))
    return rgb_s, out, scale_intrinsics(K, 1.0 / factor, 1.0 / factor)


@dataclass
class PreparedFrame:
    """A frame at the backend's working resolution, with lazily built Open3D views.

    Attributes:
        rgb: h x w x 3 uint8; depth_m: h x w float32 (0 invalid, clipped to depth_max);
        K: 3x3 of the working resolution; valid_fraction: share of valid depth pixels;
        index: position in the sequence (-1 when unknown); name: frame name.
    """

    rgb: np.ndarray
    depth_m: np.ndarray
    K: np.ndarray
    valid_fraction: float
    index: int = -1
    name: str = ""
    _cache: dict = field(default_factory=dict, repr=False)

    @property
    def signature(self) -> int:
        """Cheap fingerprint of the depth image, to spot repeated frames."""
        if "sig" not in self._cache:
            self._cache["sig"] = hash(self.depth_m[::7, ::7].tobytes())
        return self._cache["sig"]

    def rgbd_t(self):
        """open3d.t.geometry.RGBDImage (float32 colour in [0, 1], float32 metres: use depth_scale=1).

        Colour is given as float: with uint8 colour the tensor Hybrid/Intensity
        odometry of Open3D 0.20 gave run-to-run scattered results (mm-level) here.
        """
        if "rgbd_t" not in self._cache:
            import open3d as o3d

            self._cache["rgbd_t"] = o3d.t.geometry.RGBDImage(
                o3d.t.geometry.Image(np.ascontiguousarray(self.rgb, dtype=np.float32) * np.float32(1.0 / 255.0)),
                o3d.t.geometry.Image(np.ascontiguousarray(self.depth_m)),
            )
        return self._cache["rgbd_t"]

    def K_t(self):
        if "K_t" not in self._cache:
            import open3d as o3d

            self._cache["K_t"] = o3d.core.Tensor(self.K)
        return self._cache["K_t"]

    def depth_t_sub(self, stride: int):
        """(open3d Image of depth[::stride, ::stride], its 3x3 K tensor): a cheap view for the
        information matrix (its shape, not its scale, is what `posegraph` uses)."""
        key = ("depth_sub", stride)
        if key not in self._cache:
            import open3d as o3d

            K = self.K.copy()
            K[:2] /= stride  # pixel u_sub samples u = stride * u_sub (no half-pixel shift)
            self._cache[key] = (o3d.t.geometry.Image(np.ascontiguousarray(self.depth_m[::stride, ::stride])),
                                o3d.core.Tensor(K))
        return self._cache[key]

    def pyramid(self, levels: int, depth_max: float, depth_diff_m: float, intensity_scale: float = 1.0):
        """odometry.pyramid.FramePyramid of this frame (built once, shared by every pair it is in)."""
        key = ("pyr", levels, depth_max, depth_diff_m, intensity_scale)
        if key not in self._cache:
            from odometry.pyramid import FramePyramid

            self._cache[key] = FramePyramid(self.rgb, self.depth_m, self.K, levels, depth_max, depth_diff_m,
                                            intensity_scale)
        return self._cache[key]

    def points(self, stride: int = 1) -> np.ndarray:
        """M x 3 float64 camera-frame points of valid pixels (every `stride`-th pixel)."""
        key = ("pts", stride)
        if key not in self._cache:
            from mvss_geo.geometry import depth_to_points

            self._cache[key] = depth_to_points(self.depth_m, self.K, stride).astype(np.float64)
        return self._cache[key]

    def cloud(self, voxel_m: float, with_color: bool = False, source_voxel_m: Optional[float] = None):
        """Voxel-downsampled legacy open3d PointCloud with normals (camera frame).

        With `source_voxel_m`, it is made from that (finer, cached) cloud instead of
        all pixels, which is much cheaper for the coarse levels of a pyramid.
        """
        key = ("cloud", voxel_m, with_color)
        if key not in self._cache:
            import open3d as o3d

            if source_voxel_m is not None:
                pc = o3d.geometry.PointCloud(self.cloud(source_voxel_m, with_color)).voxel_down_sample(voxel_m)
            else:
                valid = self.depth_m > 0
                from mvss_geo.geometry import backproject

                xyz = backproject(self.depth_m, self.K)[valid].astype(np.float64)
                pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(xyz))
                if with_color:
                    pc.colors = o3d.utility.Vector3dVector(self.rgb[valid].astype(np.float64) / 255.0)
                pc = pc.voxel_down_sample(voxel_m)
            pc.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=voxel_m * 2.5, max_nn=20))
            pc.orient_normals_towards_camera_location(np.zeros(3))
            self._cache[key] = pc
        return self._cache[key]

    def conditioning(self, voxel_m: float) -> float:
        """How well this view's geometry alone pins down a rigid motion, in [0, 1]: the smallest over the
        largest eigenvalue of the point-to-plane normal matrix sum J^T J of its voxel cloud, with
        J = [(p - c) x n / L, n] (c the centroid, L the median distance to it, so that rotation and
        translation weigh alike). About 0.1-0.3 for a room or a tote of objects; near 0 where one
        plane dominates, which leaves motions along it and turns about its normal unmeasured."""
        key = ("cond", voxel_m)
        if key not in self._cache:
            pc = self.cloud(voxel_m)
            pts, normals = np.asarray(pc.points), np.asarray(pc.normals)
            if len(pts) < 6 or len(normals) != len(pts):
                self._cache[key] = 0.0
            else:
                q = pts - pts.mean(axis=0)
                scale = float(np.median(np.linalg.norm(q, axis=1))) or 1.0
                J = np.concatenate([np.cross(q, normals) / scale, normals], axis=1)
                ev = np.linalg.eigvalsh(J.T @ J)
                self._cache[key] = float(max(ev[0], 0.0) / ev[-1]) if ev[-1] > 0 else 0.0
        return self._cache[key]


def prepare(frame: RGBDFrame, downsample: int = 1, depth_max: float = 3.0, depth_min: float = 0.1,
            index: int = -1) -> PreparedFrame:
    """Downsample, clip depth to [depth_min, depth_max] and wrap `frame` for a backend."""
    depth = np.where(np.isfinite(frame.depth_m), frame.depth_m, 0.0).astype(np.float32)
    rgb, depth, K = downsample_frame(frame.rgb, depth, frame.K, downsample)
    depth = np.where((depth >= depth_min) & (depth <= depth_max), depth, 0.0).astype(np.float32)
    return PreparedFrame(rgb=rgb, depth_m=depth, K=np.asarray(K, dtype=np.float64),
                         valid_fraction=float(np.count_nonzero(depth)) / depth.size,
                         index=index, name=frame.name)

