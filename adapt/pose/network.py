"""PoseExpNet (SfMLearner, Zhou et al. 2017), as in REFERENCE.md section 5 / SfmLearner-Pytorch.

Input: a target and N reference RGB images scaled to [-1, 1], concatenated on
channels. Output: N 6-vectors [tx, ty, tz, rx, ry, rz] giving T_ref_tgt (maps
points of the target camera into the reference camera; metres, because the
photometric loss warps through metric sensor depth) and explainability masks
at 4 scales (1, 1/2, 1/4, 1/8 of the input). Rotation parameterisation:
"euler" (published code: R = Rx @ Ry @ Rz) or "axisangle" (rotation vector).

Pivot (`pivot="depth"`, an option of this implementation, off by default): the
6-vector is read as a rotation R about a pivot point c in the target camera
(c = (0, 0, median valid target depth)) plus a residual translation t', i.e.
X_ref = R (X_tgt - c) + c + t', so t = t' + c - R c. A camera orbiting a fixated
point (the synthetic target domain, GraspNet-like turntable videos) is then a pure
rotation (t' ~ 0), instead of a translation and a rotation that must cancel each
other exactly (in the plain parameterisation each alone is worse than the
identity, so the loss has a narrow curved valley; docs/sfm.md). It is a change of
variables only: every SE(3) pose is still reachable.

Symmetric output (`symmetric=True`, an option, off by default): the encoder runs on
(target, ref) and on (ref, target) in one batch and the pose is half their
difference, pose(t, r) = (f(t, r) - f(r, t)) / 2, so swapping the images negates
the 6-vector (to first order the inverse pose). An input-independent output, the
collapse seen on the synthetic orbits (the same pose for both orders of a pair,
docs/sfm.md), then cancels to zero and cannot lower the loss; the net has to
compare the two images. Costs a second encoder pass (the masks come from the first).
"""
from __future__ import annotations

import torch
import torch.nn as nn

PIVOTS = ("none", "depth")
CONV_CHANNELS = (16, 32, 64, 128, 256, 256, 256)
CONV_KERNELS = (7, 5, 3, 3, 3, 3, 3)
UPCONV_CHANNELS = (256, 128, 64, 32, 16)


def _conv(c_in: int, c_out: int, k: int) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(c_in, c_out, k, stride=2, padding=(k - 1) // 2), nn.ReLU(inplace=True))


def _upconv(c_in: int, c_out: int) -> nn.Sequential:
    return nn.Sequential(nn.ConvTranspose2d(c_in, c_out, 4, stride=2, padding=1), nn.ReLU(inplace=True))


class PoseExpNet(nn.Module):
    """SfMLearner pose + explainability network.

    Args:
        n_refs: number of reference images per target (the MVSS pair: 1).
        output_exp: build the explainability decoder (masks); without it `forward` returns no masks.
        rotation: "euler" or "axisangle" (how `pose_vec_to_mat` reads the last 3 outputs).
        pivot: "none" (t is the translation, SfMLearner) or "depth" (rotation about the point on the
            optical axis at the target's median depth, see the module docstring); `to_matrix` applies it.
        symmetric: antisymmetric pose output, pose(t, r) = (f(t, r) - f(r, t)) / 2 (n_refs = 1 only).
    """

    def __init__(self, n_refs: int = 1, output_exp: bool = True, rotation: str = "euler",
                 pivot: str = "none", symmetric: bool = False) -> None:
        super().__init__()
        if rotation not in ("euler", "axisangle"):
            raise ValueError(f"rotation must be 'euler' or 'axisangle', got {rotation!r}")
        if pivot not in PIVOTS:
            raise ValueError(f"pivot must be one of {PIVOTS}, got {pivot!r}")
        self.n_refs = n_refs
        self.output_exp = output_exp
        self.rotation = rotation
        self.pivot = pivot
        self.symmetric = bool(symmetric)
        chans = (3 * (1 + n_refs),) + CONV_CHANNELS
        self.convs = nn.ModuleList(_conv(chans[i], chans[i + 1], k) for i, k in enumerate(CONV_KERNELS))
        if symmetric and n_refs != 1:
            raise ValueError("symmetric=True needs n_refs == 1")
        self.pose_pred = nn.Conv2d(CONV_CHANNELS[-1], 6 * n_refs, 1)
        if output_exp:
            up = (CONV_CHANNELS[4],) + UPCONV_CHANNELS
            self.upconvs = nn.ModuleList(_upconv(up[i], up[i + 1]) for i in range(5))
            # heads on upconv4 (1/8), upconv3 (1/4), upconv2 (1/2), upconv1 (1/1)
            self.mask_heads = nn.ModuleList(nn.Conv2d(UPCONV_CHANNELS[i], n_refs, 3, padding=1) for i in (1, 2, 3, 4))
        self._init_weights()

    def _init_weights(self) -> None:
        for m in self.modules():
            if isinstance(m, (nn.Conv2d, nn.ConvTranspose2d)):
                nn.init.xavier_uniform_(m.weight)
                nn.init.zeros_(m.bias)

    def forward(self, target: torch.Tensor, refs: torch.Tensor) -> tuple[torch.Tensor, list[torch.Tensor]]:
        """Pose of the target relative to each reference, and explainability masks.

        Args:
            target: [B x 3 x H x W] in [-1, 1].
            refs: [B x 3N x H x W] (N references concatenated on channels) in [-1, 1].
        Returns:
            pose: [B x N x 6] [tx, ty, tz, rx, ry, rz] of T_ref_tgt.
            masks: 4 tensors [B x N x H/s x W/s] for s = 1, 2, 4, 8 (finest first), in (0, 1);
                an empty list without the decoder.
        """
        x = torch.cat([target, refs], dim=1)
        b = x.shape[0]
        if self.symmetric:  # both orders in one batch; the masks use the first half only
            x = torch.cat([x, torch.cat([refs, target], dim=1)], dim=0)
        feats = []
        for conv in self.convs:
            x = conv(x)
            feats.append(x)
        pose = self.pose_pred(feats[-1]).mean(dim=(2, 3))
        if self.symmetric:
            pose = 0.5 * (pose[:b] - pose[b:])
            feats = [f[:b] for f in feats]
        pose = 0.01 * pose.view(b, self.n_refs, 6)
        if not self.output_exp:
            return pose, []
        # decoder: from conv5 up to full size, cropping each to the encoder size at that level
        sizes = [f.shape[-2:] for f in feats[:4][::-1]] + [target.shape[-2:]]  # conv4, conv3, conv2, conv1, input
        y = feats[4]
        ups = []
        for upconv, (h, w) in zip(self.upconvs, sizes):
            y = upconv(y)[:, :, :h, :w]
            ups.append(y)
        masks = [torch.sigmoid(head(ups[i])) for head, i in zip(self.mask_heads, (1, 2, 3, 4))]
        return pose, masks[::-1]

    def to_matrix(self, vec: torch.Tensor, depth_t: torch.Tensor | None = None) -> torch.Tensor:
        """[B x 6] output vectors -> [B x 4 x 4] T_ref_tgt, with this net's rotation and pivot.

        depth_t: [B x 1 x H x W] target depth (metres, 0 invalid); needed when pivot == "depth".
        """
        if self.pivot == "none":
            return pose_vec_to_mat(vec, self.rotation)
        if depth_t is None:
            raise ValueError("PoseExpNet(pivot='depth').to_matrix needs the target depth")
        return pose_vec_to_mat(vec, self.rotation, pivot_from_depth(depth_t).to(vec.dtype))


# ------------------------------------------------------------- pose vectors
def euler_to_mat(angles: torch.Tensor) -> torch.Tensor:
    """[B x 3] (rx, ry, rz) radians -> [B x 3 x 3] R = Rx @ Ry @ Rz (SfmLearner-Pytorch `euler2mat`)."""
    x, y, z = angles.unbind(-1)
    one, zero = torch.ones_like(x), torch.zeros_like(x)
    cx, sx, cy, sy, cz, sz = x.cos(), x.sin(), y.cos(), y.sin(), z.cos(), z.sin()
    Rx = torch.stack([one, zero, zero, zero, cx, -sx, zero, sx, cx], -1).view(-1, 3, 3)
    Ry = torch.stack([cy, zero, sy, zero, one, zero, -sy, zero, cy], -1).view(-1, 3, 3)
    Rz = torch.stack([cz, -sz, zero, sz, cz, zero, zero, zero, one], -1).view(-1, 3, 3)
    return Rx @ Ry @ Rz


def axisangle_to_mat(rotvec: torch.Tensor) -> torch.Tensor:
    """[B x 3] rotation vectors -> [B x 3 x 3] (Rodrigues, stable near zero)."""
    theta2 = (rotvec * rotvec).sum(-1, keepdim=True)
    theta = torch.sqrt(theta2 + 1e-12)
    # sin(t)/t and (1-cos t)/t^2 with Taylor expansion for tiny angles
    small = theta2 < 1e-8
    a = torch.where(small, 1 - theta2 / 6, torch.sin(theta) / theta)
    b = torch.where(small, 0.5 - theta2 / 24, (1 - torch.cos(theta)) / theta2.clamp_min(1e-12))
    wx, wy, wz = rotvec.unbind(-1)
    zero = torch.zeros_like(wx)
    Kx = torch.stack([zero, -wz, wy, wz, zero, -wx, -wy, wx, zero], -1).view(-1, 3, 3)
    eye = torch.eye(3, dtype=rotvec.dtype, device=rotvec.device).expand_as(Kx)
    return eye + a[..., None] * Kx + b[..., None] * (Kx @ Kx)


def pivot_from_depth(depth_t: torch.Tensor, default_m: float = 1.0) -> torch.Tensor:
    """[B x 3] pivots (0, 0, median valid depth) of [B x 1 x H x W] target depths (default_m if none valid)."""
    d = depth_t.reshape(depth_t.shape[0], -1).float()
    med = torch.nanmedian(torch.where(d > 0, d, torch.full_like(d, float("nan"))), dim=1).values
    out = torch.zeros((d.shape[0], 3), dtype=torch.float32, device=d.device)
    out[:, 2] = torch.nan_to_num(med, nan=default_m)
    return out


def pose_vec_to_mat(vec: torch.Tensor, rotation: str = "euler", pivot: torch.Tensor | None = None) -> torch.Tensor:
    """[B x 6] [tx, ty, tz, r1, r2, r3] -> [B x 4 x 4] homogeneous transforms.

    pivot: optional [B x 3] points c: the vector is then a rotation about c plus t',
    T = [R | t' + c - R c].
    """
    R = euler_to_mat(vec[:, 3:]) if rotation == "euler" else axisangle_to_mat(vec[:, 3:])
    T = torch.zeros(vec.shape[0], 4, 4, dtype=vec.dtype, device=vec.device)
    T[:, :3, :3] = R
    t = vec[:, :3]
    if pivot is not None:
        t = t + pivot - (R @ pivot[..., None])[..., 0]
    T[:, :3, 3] = t
    T[:, 3, 3] = 1.0
    return T
