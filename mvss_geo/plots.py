"""Plots (matplotlib, Agg backend; imported only by CLIs, never by the library core)."""
from __future__ import annotations

import io
from pathlib import Path
from typing import Optional, Sequence, Union

import numpy as np

from mvss_geo.io_utils import atomic_write_bytes


def _pyplot():
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def plot_trajectories(path: Union[str, Path], positions_ref: np.ndarray, estimates: Sequence[np.ndarray],
                      labels: Optional[Sequence[str]] = None, errors: Optional[np.ndarray] = None,
                      title: str = "", axes: tuple[int, int] = (0, 1)) -> Path:
    """Top view of a reference path and one or more (aligned) estimates, written atomically as PNG.

    Args:
        path: output PNG.
        positions_ref: N x 3 reference positions (metres).
        estimates: list of M_k x 3 estimated positions in the reference frame.
        labels: legend names of the estimates.
        errors: (M_0,) per-pose errors of the first estimate: it is then drawn coloured by error
            (metres) with a colour bar.
        axes: which two coordinates form the plane of the view (default x, y).
    """
    plt = _pyplot()
    a, b = axes
    fig, ax = plt.subplots(figsize=(6.4, 5.2), dpi=100)
    ref = np.asarray(positions_ref)
    ax.plot(ref[:, a], ref[:, b], "--", color="0.3", lw=1.2, label="reference")
    labels = list(labels) if labels else [f"estimate {k}" for k in range(len(estimates))]
    for k, est in enumerate(estimates):
        est = np.asarray(est)
        if k == 0 and errors is not None:
            ax.plot(est[:, a], est[:, b], "-", color="0.75", lw=0.8)
            sc = ax.scatter(est[:, a], est[:, b], c=np.asarray(errors), s=6, cmap="viridis", label=labels[k])
            fig.colorbar(sc, ax=ax, label="error (m)")
        else:
            ax.plot(est[:, a], est[:, b], "-", lw=1.2, label=labels[k])
    names = "xyz"
    ax.set_xlabel(f"{names[a]} (m)")
    ax.set_ylabel(f"{names[b]} (m)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, lw=0.3)
    ax.legend(loc="best", fontsize=8)
    if title:
        ax.set_title(title, fontsize=10)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    plt.close(fig)
    return atomic_write_bytes(path, buf.getvalue())
