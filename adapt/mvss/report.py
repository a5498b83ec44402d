"""Report of `mvss compare`: Markdown + JSON + PNG plots, and segmentation overlays."""
from __future__ import annotations

import re
from pathlib import Path
from typing import Optional

import numpy as np

from mvss_geo.io_utils import atomic_imwrite, atomic_write_json, atomic_write_text

KEYS = ("overlap_p", "overlap_r", "overlap_f", "boundary_p", "boundary_r", "boundary_f")


def is_repeat_row(name: str, of: Optional[str] = None) -> bool:
    """Whether row `name` repeats row `of` (None: any MVSS row) with another adaptation seed: `OF-seedK`
    (`CompareConfig.repeats`)."""
    return re.fullmatch((re.escape(of) if of else r"mvss-.+") + r"-seed\d+", name) is not None


# ------------------------------------------------------------------ overlays
def colorize(labels: np.ndarray) -> np.ndarray:
    """H x W labels -> H x W x 3 uint8, a fixed colour per label id, background black, ignore grey."""
    rng = np.random.default_rng(12345)
    lut = rng.integers(60, 255, size=(int(max(labels.max(), 0)) + 2, 3)).astype(np.uint8)
    lut[0] = 0
    out = lut[np.clip(labels, 0, None)]
    out[labels < 0] = 128
    return out


def overlay(rgb: np.ndarray, labels: np.ndarray, alpha: float = 0.55) -> np.ndarray:
    """Colour labels blended over the image (background left as the image)."""
    col = colorize(labels).astype(np.float32)
    img = rgb.astype(np.float32)
    m = (labels != 0)[..., None]
    return np.where(m, (1 - alpha) * img + alpha * col, img).clip(0, 255).astype(np.uint8)


def overlay_indices(sequence, n: int = 3) -> list[int]:
    """`n` frame indices spread over a sequence."""
    return [int(i) for i in np.linspace(0, len(sequence) - 1, n).round()] if n > 1 else [0]


def captioned(tile: np.ndarray, text: str) -> np.ndarray:
    """The tile with a black caption bar above it (white text, scaled to the tile's width)."""
    import cv2

    h = max(14, tile.shape[1] // 16)
    bar = np.zeros((h, tile.shape[1], 3), np.uint8)
    cv2.putText(bar, text, (4, h - 4), cv2.FONT_HERSHEY_SIMPLEX, h / 30.0, (255, 255, 255), 1, cv2.LINE_AA)
    return np.concatenate([bar, tile], axis=0)


def write_overlays(segmenter, sequence, out_dir: Path, n: int = 3, before: Optional[list] = None,
                   names: tuple[str, str] = ("before", "after")) -> list[str]:
    """For `n` frames spread over `sequence`: RGB | ground truth (where the frame has labels) | [before |]
    prediction, captioned, one PNG each.

    `before`: predictions of the same frames by another network (e.g. the pretrained one), shown
    before this segmenter's; `names`: the captions of those two tiles.
    """
    idx = overlay_indices(sequence, n)
    frames = [sequence[i] for i in idx]
    preds = segmenter.segment_batch(frames)
    paths = []
    for k, (i, f, p) in enumerate(zip(idx, frames, preds)):
        tiles = [captioned(f.rgb, "RGB")]
        if f.labels is not None:
            tiles.append(captioned(overlay(f.rgb, f.labels), "ground truth"))
        if before is not None:
            tiles.append(captioned(overlay(f.rgb, before[k]), names[0]))
        tiles.append(captioned(overlay(f.rgb, p), names[1] if before is not None else "prediction"))
        path = Path(out_dir) / f"{sequence.name}_{i:04d}.png"
        atomic_imwrite(path, np.concatenate(tiles, axis=1))
        paths.append(str(path))
    return paths


# --------------------------------------------------------------------- plots
def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_f_per_row(rows: list[dict], path: Path, domain: str = "target") -> None:
    plt = _plt()
    names = [r["name"] for r in rows]
    x = np.arange(len(names))
    fig, ax = plt.subplots(figsize=(max(6, 0.9 * len(names) + 2), 4))
    for k, (split, key, off) in enumerate([("heldout_scenes", "overlap_f", -0.3), ("heldout_scenes", "boundary_f", -0.1),
                                           ("adapted_scenes", "overlap_f", 0.1), ("adapted_scenes", "boundary_f", 0.3)]):
        ax.bar(x + off, [r[split][key] for r in rows], 0.2,
               label=f"{key.replace('_', ' ')} ({split.split('_')[0]})")
    ax.set_xticks(x, names, rotation=30, ha="right")
    ax.set_ylabel("%")
    ax.set_ylim(0, 100)
    ax.legend(fontsize=8)
    ax.set_title(f"Segmentation F per row (synthetic {domain} benchmark)")
    fig.tight_layout()
    _save(fig, path)


def plot_ate(rows: list[dict], path: Path, ate_only: list[dict] = ()) -> None:
    plt = _plt()
    vals = {r["name"].replace("mvss-", ""): r["ate_m"] for r in rows
            if r.get("ate_m") is not None and "gap" not in r["name"] and "nodense" not in r["name"]
            and "paper" not in r["name"]}
    vals.update({a["pose"]: a["ate_m"] for a in ate_only if a["ate_m"] is not None})
    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.bar(list(vals), [100 * v for v in vals.values()])
    ax.set_ylabel("ATE RMSE (cm)")
    ax.set_title("Pose source accuracy on the adapted scenes")
    fig.tight_layout()
    _save(fig, path)


def plot_gap_sweep(rows: list[dict], path: Path) -> None:
    pts = sorted((r["adapt_config"]["gap"], r["heldout_scenes"]["overlap_f"], r["heldout_scenes"]["boundary_f"])
                 for r in rows if r.get("adapt_config"))
    if not pts:
        return
    plt = _plt()
    fig, ax = plt.subplots(figsize=(5, 3.5))
    g, of, bf = zip(*pts)
    ax.plot(g, of, "o-", label="Overlap F")
    ax.plot(g, bf, "s-", label="Boundary F")
    ax.set_xlabel("frame gap")
    ax.set_ylabel("% (held-out scenes)")
    ax.legend()
    fig.tight_layout()
    _save(fig, path)


def plot_curve(rows: list[dict], path: Path) -> None:
    """Held-out F of the default MVSS row against adapted scenes, with the pretrained and supervised
    levels and the 75 % gap target."""
    by = {r["name"]: r for r in rows}
    mv = next((r for r in rows if r.get("curve")), None)
    if mv is None:
        return
    plt = _plt()
    fig, ax = plt.subplots(figsize=(5.5, 3.8))
    k = [0] + [p["scenes"] for p in mv["curve"]]
    pre = by.get("pretrained")
    for key, style in (("overlap_f", "o-"), ("boundary_f", "s-")):
        start = [pre["heldout_scenes"][key]] if pre else [float("nan")]
        ax.plot(k, start + [p["heldout_scenes"][key] for p in mv["curve"]], style, label=key.replace("_", " ").title())
    sup = by.get("supervised")
    if pre and sup:
        lo, hi = pre["heldout_scenes"]["overlap_f"], sup["heldout_scenes"]["overlap_f"]
        ax.axhline(hi, color="k", lw=0.8, ls="--", label=f"supervised Overlap F {hi:.1f}")
        ax.axhline(lo + 0.75 * (hi - lo), color="tab:red", lw=0.8, ls=":", label="75 % of the gap")
    ax.set_xscale("symlog", linthresh=1)
    ax.set_xlabel("adapted scenes (one pass)")
    ax.set_ylabel("% (held-out scenes)")
    ax.set_title(mv["name"])
    ax.legend(fontsize=8)
    fig.tight_layout()
    _save(fig, path)


def f_vs_ate_rows(rows: list[dict]) -> tuple[list[dict], list[dict]]:
    """(sweep rows: ground truth + controlled error, sorted by ATE; real pose-source rows) of a report.
    Every row of the sweep has the same adaptation seed: repeats with other seeds (-seedK) are left out."""
    sweep = sorted([r for r in rows if r["name"] == "mvss-gt" or "-ate" in r["name"]], key=lambda r: r["ate_m"] or 0)
    real = [r for r in rows if r["name"].startswith("mvss-") and r["name"] != "mvss-gt" and "-ate" not in r["name"]
            and r.get("ate_m") is not None and not any(x in r["name"] for x in ("-gap", "-nodense", "-paper"))
            and not is_repeat_row(r["name"])]
    return sweep, real


def plot_f_vs_ate(rows: list[dict], path: Path) -> None:
    """Overlap F (adapted and held-out scenes) against the ATE of the poses the adaptation used: the
    controlled-error sweep as curves, every real pose source as a labelled point, pretrained and
    supervised levels as lines."""
    sweep, real = f_vs_ate_rows(rows)
    if len(sweep) < 2:
        return
    plt = _plt()
    by = {r["name"]: r for r in rows}
    fig, ax = plt.subplots(figsize=(6.5, 4.2))
    for split, colour in (("adapted_scenes", "tab:blue"), ("heldout_scenes", "tab:orange")):
        x = [max(100 * (r["ate_m"] or 0), 0.05) for r in sweep]
        ax.plot(x, [r[split]["overlap_f"] for r in sweep], "o-", color=colour,
                label=f"gt + drift/noise, {split.split('_')[0]} scenes")
        for r in real:
            ax.plot(max(100 * r["ate_m"], 0.05), r[split]["overlap_f"], "*", ms=11, color=colour)
            if split == "adapted_scenes":
                ax.annotate(r["name"][len("mvss-"):], (max(100 * r["ate_m"], 0.05), r[split]["overlap_f"]),
                            textcoords="offset points", xytext=(5, 5), fontsize=8)
        for name, ls in (("pretrained", ":"), ("supervised", "--")):
            if name in by:
                ax.axhline(by[name][split]["overlap_f"], color=colour, lw=0.8, ls=ls)
    ax.set_xscale("log")
    ax.set_xlabel("ATE RMSE of the poses used (cm; gt shown at 0.05)")
    ax.set_ylabel("Overlap F (%)")
    ax.set_title("F against pose error (dotted: pretrained, dashed: supervised)", fontsize=10)
    ax.legend(fontsize=8)
    fig.tight_layout()
    _save(fig, path)


def _save(fig, path: Path) -> None:
    import io

    from mvss_geo.io_utils import atomic_write_bytes

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    atomic_write_bytes(path, buf.getvalue())
    import matplotlib.pyplot as plt

    plt.close(fig)


# ------------------------------------------------------------------ markdown
def _table(rows: list[dict], split: str) -> list[str]:
    lines = ["| row | Overlap P | R | F | Boundary P | R | F | ATE (cm) | pairs/s |", "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        s = r[split]
        ate = "" if r.get("ate_m") is None else f"{100 * r['ate_m']:.2f}"
        pps = f"{r['run']['pairs_per_second']:.2f}" if r.get("run") else ""
        label = r["name"] + (" (fine-tuned here with adapt-scene labels)" if "supervised_finetuned" in str(r.get("weights")) else "")
        lines.append(f"| {label} | " + " | ".join(f"{s[k]:.1f}" for k in KEYS) + f" | {ate} | {pps} |")
    return lines


def write_report(report: dict, out_dir: Path, command: str = "") -> dict[str, str]:
    """report.json, report.md and the plots into out_dir; returns their paths."""
    out_dir = Path(out_dir)
    rows = report["rows"]
    default_pose = report["config"]["default_pose"]
    paths = {"json": str(atomic_write_json(out_dir / "report.json", report))}
    plot_f_per_row(rows, out_dir / "f_per_row.png", report["config"].get("domain", "target"))
    plot_ate(rows, out_dir / "ate_per_pose.png", report.get("ate_only") or [])
    gap_rows = [r for r in rows if r["name"] == f"mvss-{default_pose}" or r["name"].startswith(f"mvss-{default_pose}-gap")]
    plot_gap_sweep(gap_rows, out_dir / "gap_sweep.png")
    plot_curve(rows, out_dir / "curve.png")
    plot_f_vs_ate(rows, out_dir / "f_vs_ate.png")
    cfg = report["config"]
    t = report["targets"]
    domain = cfg.get("domain", "target")
    md = [f"# MVSS comparison on the synthetic {domain} benchmark", ""]
    if command:
        md += [f"Command: `{command}`", ""]
    md += [f"{cfg['adapt_scenes']} adapted + {cfg['heldout_scenes']} held-out {domain} scenes of {cfg['frames']} frames "
           f"at {cfg['render_size'][0]}x{cfg['render_size'][1]}; evaluation every {cfg['eval_every']} frames "
           f"(at most {cfg['eval_max_frames']} per scene). Numbers in percent.", "",
           "## Table I, held-out scenes (never adapted on)", ""] + _table(rows, "heldout_scenes")
    md += ["", "## Table I, the adapted scenes (labels never used)", ""] + _table(rows, "adapted_scenes")
    if gap_rows:
        md += ["", f"## Table II, frame gap ({default_pose} poses), held-out scenes", "",
               "| gap | Overlap P | R | F | Boundary P | R | F |", "|---|---|---|---|---|---|---|"]
        for r in sorted(gap_rows, key=lambda r: r["adapt_config"]["gap"]):
            s = r["heldout_scenes"]
            md.append(f"| {r['adapt_config']['gap']} | " + " | ".join(f"{s[k]:.1f}" for k in KEYS) + " |")
    sweep, real = f_vs_ate_rows(rows)
    if len(sweep) >= 2:
        md += ["", "## Segmentation F against pose error (`f_vs_ate.png`)", "",
               "| poses | ATE (cm) | adapted Overlap F | adapted Boundary F | held-out Overlap F | held-out Boundary F |",
               "|---|---|---|---|---|---|"]
        for r in sorted(sweep + real, key=lambda r: r["ate_m"] or 0):
            a, h = r["adapted_scenes"], r["heldout_scenes"]
            md.append(f"| {r['name'][len('mvss-'):]} | {100 * (r['ate_m'] or 0):.2f} | {a['overlap_f']:.1f} | "
                      f"{a['boundary_f']:.1f} | {h['overlap_f']:.1f} | {h['boundary_f']:.1f} |")
    curve_row = next((r for r in rows if r.get("curve")), None)
    if curve_row:
        by = {r["name"]: r for r in rows}
        pre, sup = by.get("pretrained"), by.get("supervised")
        gap = (sup["heldout_scenes"]["overlap_f"] - pre["heldout_scenes"]["overlap_f"]) if pre and sup else None
        md += ["", f"## Learning curve ({curve_row['name']}, held-out scenes during the one pass)", "",
               "| share of the run (scenes) | steps | Overlap F | Boundary F | gap recovered |", "|---|---|---|---|---|"]
        for p in curve_row["curve"]:
            h = p["heldout_scenes"]
            rec = f"{100 * (h['overlap_f'] - pre['heldout_scenes']['overlap_f']) / gap:.0f} %" if gap else ""
            md.append(f"| {p['scenes']} | {p['steps']} | {h['overlap_f']:.1f} | {h['boundary_f']:.1f} | {rec} |")
    if report.get("ate_only"):
        md += ["", "## Pose sources on the adapted scenes (tracking only)", "",
               "| pose source | ATE RMSE (cm) | reliable frames | ms / frame |", "|---|---|---|---|"]
        for a in report["ate_only"]:
            ate = "n/a" if a["ate_m"] is None else f"{100 * a['ate_m']:.2f}"
            ms = "" if a["ms_per_frame"] is None else f"{a['ms_per_frame']:.0f}"
            md.append(f"| {a['pose']} | {ate} | {100 * a['reliable_share']:.0f} % | {ms} |")
    md += ["", "## Targets", ""]
    def pct(x: Optional[float]) -> str:
        return "n/a" if x is None else f"{100 * x:.0f} %"

    for split in ("heldout_scenes", "adapted_scenes"):
        tt = t.get(split, {})
        spread = tt.get("overlap_f_gap_recovered_range")
        repeats = ""
        if spread:
            repeats = (f" (mean of {tt['repeats']} adaptation seeds: Overlap F {tt['overlap_f_mean']:.1f}, Boundary F "
                       f"{tt['boundary_f_mean']:.1f}; a single seed {pct(spread[0])} to {pct(spread[1])})")
        md.append(f"- {split.replace('_', ' ')}: Overlap-F gap recovered {pct(tt.get('overlap_f_gap_recovered'))}"
                  f"{repeats}; Boundary-F gap recovered {pct(tt.get('boundary_f_gap_recovered'))}; "
                  f"Overlap F change {tt.get('overlap_f_change', float('nan')):+.1f}; "
                  f"Boundary F change {tt.get('boundary_f_change', float('nan')):+.1f}; "
                  f"{default_pose} minus gt poses {tt.get('geometric_minus_gt_overlap_f', float('nan')):+.1f} F points")
    if "pairs_per_second" in t:
        md.append(f"- speed ({default_pose}, end to end incl. tracking): {t['pairs_per_second']:.2f} pairs/s; "
                  "seconds by stage: " + ", ".join(f"{k} {v:.1f}" for k, v in t["seconds_by_stage"].items()))
        md.append(f"- peak memory of the compare process: {t['peak_rss_mb']:.0f} MB")
    md += ["", "Plots: `f_per_row.png`, `ate_per_pose.png`, `gap_sweep.png`" + (", `curve.png`" if curve_row else "")
           + (", `f_vs_ate.png`" if len(sweep) >= 2 else "")
           + "; overlays (image | gt | [pretrained |] this row, on the first held-out scene): "
           "`overlays/ROW/`.", ""]
    paths["md"] = str(atomic_write_text(out_dir / "report.md", "\n".join(md)))
    return paths
