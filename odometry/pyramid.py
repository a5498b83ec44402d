"""Per-frame image pyramids for the dense RGB-D odometry, built once per frame.

Open3D's `rgbd_odometry_multi_scale` rebuilds both frames' pyramids (depth, grey,
vertex maps, Sobel gradients) on every call, so in a frame-to-frame chain every
pyramid is built twice (each frame is source once and target once). Here each
frame carries its own pyramid (cached on the `PreparedFrame`), and the
Gauss-Newton iterations are driven level by level from Python with Open3D's
single-iteration kernels (`compute_odometry_result_hybrid` / `_intensity`).

Sub-pixel target lookup. Open3D's kernels associate a source pixel with the
target pixel NEAREST to its projection (``roundf``) and read the target
intensity, depth and gradients there: the residual is piecewise constant in the
pose. Gauss-Newton then does not converge; it keeps jumping by a fraction of a
pixel (2-5 mm per iteration at 320x240 on the 7-Scenes kitchen) and stops
wherever the last iteration left it, with a systematic error of ~1 mm and
0.1 deg per frame pair on exact synthetic data. The kernels only need the
target images and the projection intrinsics to agree, not the source's size, so
the target side of each level is handed over bilinearly upsampled by
`target_upsample` (K moved with the pixels): the nearest-pixel lookup then reads
the bilinear interpolation at 1/upsample pixel. On synthetic pairs with exact
poses (40 pairs, 320x240) the error went from 1.01 mm / 0.095 deg (Open3D as is)
to 0.40 mm (x2) and 0.17 mm / 0.014 deg (x4), and the finest level converges in
a few iterations instead of oscillating.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import cv2
import numpy as np

from mvss_geo.geometry import scale_intrinsics

NAN = float("nan")

#: free float32 buffers by shape, for the large upsampled target images. Fresh multi-megabyte
#: arrays are page-faulted in on first touch, which cost ~8 ms per frame for the six 1280x960
#: images of a x4 target on the development VM (three times the resizing itself).
_POOL: dict[tuple, list] = {}
_POOL_PER_SHAPE = 12  # six images per target; two or so targets alive at a time
_POOL_MAX_BYTES = 256 * 2**20


def _take(shape: tuple) -> np.ndarray:
    free = _POOL.get(shape)
    return free.pop() if free else np.empty(shape, np.float32)


def _give(arrays) -> None:
    held = sum(a.nbytes for free in _POOL.values() for a in free)
    for a in arrays:
        free = _POOL.setdefault(a.shape, [])
        if len(free) < _POOL_PER_SHAPE and held + a.nbytes <= _POOL_MAX_BYTES:
            free.append(a)
            held += a.nbytes


def pyr_down_depth(depth: np.ndarray, diff_m: float) -> np.ndarray:
    """Half-resolution depth (NaN = invalid): the mean of the valid pixels of each 2x2 block,
    invalid where the block straddles a depth edge (spread > `diff_m`), so that no
    foreground/background mixtures appear (the kind of rule `prep.downsample_frame` uses, with
    Open3D's threshold 2 x depth_outlier_trunc; Open3D's own pyramid takes a 5x5 Gaussian of the
    neighbours within `diff_m` of the centre pixel, 6x the cost here, and the coarse levels only
    initialise the finer ones)."""
    h, w = depth.shape
    hd, wd = h // 2, w // 2
    subs = [depth[i:2 * hd:2, j:2 * wd:2] for i in (0, 1) for j in (0, 1)]
    with np.errstate(invalid="ignore"):
        stack = np.stack(subs)
        valid = np.isfinite(stack)
        n = valid.sum(0)
        s = np.where(valid, stack, np.float32(0.0)).sum(0)
        hi = np.where(valid, stack, -np.inf).max(0)
        lo = np.where(valid, stack, np.inf).min(0)
        out = (s / np.maximum(n, 1)).astype(np.float32)
        out[(n == 0) | (hi - lo > diff_m)] = np.nan
    return out


@dataclass
class SourceLevel:
    """What a frame contributes as SOURCE at one pyramid level (open3d tensors)."""

    depth: object
    gray: object
    vertex: object
    K: np.ndarray
    depth_np: np.ndarray
    gray_np: np.ndarray


@dataclass
class TargetLevel:
    """What a frame contributes as TARGET at one level: images (possibly upsampled), their
    Sobel gradients and the intrinsics to project into them."""

    depth: object
    gray: object
    depth_dx: object
    depth_dy: object
    gray_dx: object
    gray_dy: object
    K_t: object
    keep: object = None


class FramePyramid:
    """Source side of every level (built at once) and target sides (built on first use).

    Args:
        rgb: h x w x 3 uint8; depth_m: h x w float32 (0 = invalid); K: 3x3 (working resolution).
        levels: number of levels (finest = the given images).
        depth_max: depth at or beyond this is invalid (as Open3D's ClipTransform).
        depth_diff_m: blocks spreading more than this are left out when halving depth
            (Open3D's own pyramid uses 2 x depth_outlier_trunc).
        intensity_scale: grey values are multiplied by it (see RGBDOdometry's intensity_weight).
    Level index 0 is the COARSEST (the order of the iteration criteria).
    """

    def __init__(self, rgb: np.ndarray, depth_m: np.ndarray, K: np.ndarray, levels: int = 3,
                 depth_max: float = 3.0, depth_diff_m: float = 0.14, intensity_scale: float = 1.0):
        import open3d as o3d

        self._o3d = o3d
        d = np.where((depth_m > 0) & (depth_m < depth_max), depth_m, np.nan).astype(np.float32)
        g = np.ascontiguousarray(rgb, dtype=np.float32) * np.float32(1.0 / 255.0)
        if g.ndim == 3:  # float grey, Open3D's RGBToGray weights (0.299, 0.587, 0.114)
            g = cv2.cvtColor(g, cv2.COLOR_RGB2GRAY)
        if intensity_scale != 1.0:  # weights the intensity term by intensity_scale**2 (Hybrid)
            g = g * np.float32(intensity_scale)
        Kl = np.asarray(K, dtype=np.float64).copy()
        src: list[SourceLevel] = []
        for i in range(levels):
            di = o3d.t.geometry.Image(np.ascontiguousarray(d))
            gi = o3d.t.geometry.Image(np.ascontiguousarray(g))
            Kt = o3d.core.Tensor(Kl)
            src.append(SourceLevel(di.as_tensor(), gi.as_tensor(), di.create_vertex_map(Kt, NAN).as_tensor(),
                                   Kl.copy(), d, g))
            if i != levels - 1:
                d = pyr_down_depth(d, depth_diff_m)
                g = cv2.pyrDown(g, dstsize=(d.shape[1], d.shape[0]))  # 5x5 Gaussian, as Open3D's PyrDown
                # Open3D's own multi-scale halves K this way (no half-pixel shift); kept identical
                Kl = Kl / 2.0
                Kl[2, 2] = 1.0
        self.source = src[::-1]
        self._target: dict[tuple[int, int], TargetLevel] = {}
        self._strided: dict[tuple[int, int], SourceLevel] = {}

    @property
    def levels(self) -> int:
        return len(self.source)

    def source_level(self, level: int, stride: int = 1) -> SourceLevel:
        """Source side of `level`, optionally only every `stride`-th pixel (row and column): the
        kernels take the 3-D points from the vertex map, so a strided source is an exact subset
        of the source's measurements, registered against the full (upsampled) target."""
        if stride == 1:
            return self.source[level]
        key = (level, stride)
        if key not in self._strided:
            o3d = self._o3d
            s = self.source[level]
            d = np.ascontiguousarray(s.depth_np[::stride, ::stride])
            g = np.ascontiguousarray(s.gray_np[::stride, ::stride])
            v = np.ascontiguousarray(s.vertex.numpy()[::stride, ::stride])
            self._strided[key] = SourceLevel(o3d.t.geometry.Image(d).as_tensor(), o3d.t.geometry.Image(g).as_tensor(),
                                             o3d.core.Tensor(v), s.K, d, g)
        return self._strided[key]

    def target(self, level: int, upsample: int = 1) -> TargetLevel:
        key = (level, upsample)
        if key not in self._target:
            o3d = self._o3d
            s = self.source[level]
            # Sobel (3x3, unnormalised: the kernels scale it by 1/8) at the level's own resolution;
            # upsampled, the gradients are per target pixel, hence / upsample
            g_scale = np.float32(1.0 / upsample)
            imgs = [s.depth_np, s.gray_np]
            for im in (s.depth_np, s.gray_np):
                for dx, dy in ((1, 0), (0, 1)):
                    imgs.append(cv2.Sobel(im, cv2.CV_32F, dx, dy, ksize=3, scale=float(g_scale),
                                          borderType=cv2.BORDER_REPLICATE))
            K = s.K
            pooled = []
            if upsample > 1:
                # bilinear (NaN = invalid depth spreads to the interpolated pixels next to it)
                h, w = s.depth_np.shape
                shape = (h * upsample, w * upsample)
                pooled = [_take(shape) for _ in imgs]
                imgs = [cv2.resize(im, (shape[1], shape[0]), dst=out, interpolation=cv2.INTER_LINEAR)
                        for im, out in zip(imgs, pooled)]
                K = scale_intrinsics(s.K, upsample, upsample)
            t = [o3d.core.Tensor.from_numpy(np.ascontiguousarray(im, dtype=np.float32)[..., None]) for im in imgs]
            # zero-copy tensors: `keep` holds the arrays; pooled ones go back in drop_targets
            self._target[key] = TargetLevel(t[0], t[1], t[2], t[3], t[4], t[5], o3d.core.Tensor(K), (imgs, pooled))
        return self._target[key]

    def drop_targets(self) -> None:
        """Free the (large, upsampled) target images; they are rebuilt if needed again."""
        targets = list(self._target.values())
        self._target.clear()
        self._strided.clear()
        for t in targets:
            pooled = t.keep[1]
            t.depth = t.gray = t.depth_dx = t.depth_dy = t.gray_dx = t.gray_dy = t.keep = None
            _give(pooled)

    def __del__(self):
        try:
            self.drop_targets()
        except Exception:  # interpreter shutdown
            pass


def register_multiscale(source: FramePyramid, target: FramePyramid, init_T_target_source: np.ndarray,
                        iterations: Sequence[int], method: str, upsample: Sequence[int], stride: Sequence[int],
                        depth_outlier_trunc: float, depth_huber_delta: float, intensity_huber_delta: float,
                        tol_t_m: float = 0.0, tol_r_rad: float = 0.0):
    """Coarse-to-fine Gauss-Newton with Open3D's one-iteration kernels.

    Args:
        iterations / upsample / stride: per level, coarsest first (stride: source pixel stride).
        tol_t_m / tol_r_rad: a level stops once an iteration moves the pose by less than both
            (0 = always run all iterations, as Open3D's own loop in practice does).
    Returns:
        (4x4 float64 T_target_source, number of iterations run).
    """
    import open3d as o3d

    od = o3d.t.pipelines.odometry
    T = o3d.core.Tensor(np.ascontiguousarray(init_T_target_source, dtype=np.float64))
    n_run = 0
    for lvl, n in enumerate(iterations):
        s = source.source_level(lvl, int(stride[lvl]))
        t = target.target(lvl, int(upsample[lvl]))
        for _ in range(int(n)):
            if method == "Hybrid":
                r = od.compute_odometry_result_hybrid(
                    s.depth, t.depth, s.gray, t.gray, t.depth_dx, t.depth_dy, t.gray_dx, t.gray_dy, s.vertex,
                    t.K_t, T, depth_outlier_trunc, depth_huber_delta, intensity_huber_delta)
            else:
                r = od.compute_odometry_result_intensity(
                    s.depth, t.depth, s.gray, t.gray, t.gray_dx, t.gray_dy, s.vertex, t.K_t, T,
                    depth_outlier_trunc, intensity_huber_delta)
            delta = r.transformation
            T = delta @ T
            n_run += 1
            if tol_t_m > 0 or tol_r_rad > 0:
                d = delta.numpy()
                dt = float(np.linalg.norm(d[:3, 3]))
                dr = float(np.arccos(np.clip((np.trace(d[:3, :3]) - 1.0) / 2.0, -1.0, 1.0)))
                if dt < tol_t_m and dr < tol_r_rad:
                    break
    return T.numpy().astype(np.float64), n_run
