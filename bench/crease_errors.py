"""Where a noise-free cloud's errors are, by kind: ``python bench/crease_errors.py CLOUD.ply [...]``.

For each labelled cloud (PCEDNet colours, or cadset's ``label`` property with ``--label``):
the defaults' true positives, false negatives and false positives, the errors sorted by what
the saliency cut and the crease rule (``featdet.levers.creases``) see at them (δ⁰ against the
cut, the 20-neighbour two-plane fit, its angle and the point's distance to its line), the
labelled share of the points within 0.3 spacings of a two-plane line by the line's angle, and
a bound on what those local signals can tell: a lookup classifier on their bins, fitted on one
half of the cloud (x below its median) and scored on the other. The diagnosis of the seventh
pass (docs/method.md, "SHREC and the shallow creases") was measured with this.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import featdet  # noqa: E402
from featdet.io import read_cloud  # noqa: E402
from featdet.levers.creases import CREASE_WINDOW, two_plane_fit  # noqa: E402
from featdet.metrics import truth_from_cloud  # noqa: E402
from featdet.neighbors import knn  # noqa: E402

ANGLE_BINS = [(15, 20), (20, 25), (25, 30), (30, 40), (40, 60), (60, 91)]


def measure(points: np.ndarray, truth: np.ndarray) -> dict:
    """The defaults' labels, δ⁰ (the saliency with the crease rules off), the cut, the spacing
    and the two-plane fit of every point (on the defaults' normals)."""
    det = featdet.detect(points)
    raw = featdet.detect(points, {"crease_band": 0.0, "smooth_residual": 0.0})
    h, cut = det.params.spacing, det.params.saliency_threshold_abs
    if cut is None or det.params.noise_abs > 0:
        raise SystemExit("a noise-free cloud with the auto cut is needed (the crease rule is off otherwise)")
    rows = np.arange(len(points))
    fit, angle, distance = two_plane_fit(points, det.normals, rows, knn(points, 20), h)
    return dict(pred=det.labels != 0, truth=truth, d0=raw.saliency.astype(np.float64), cut=float(cut),
                h=float(h), fit=fit, angle=angle, distance=distance / h)


def error_kinds(m: dict) -> dict[str, int]:
    t, p, d0, cut, fit, a, d = (m[k] for k in ("truth", "pred", "d0", "cut", "fit", "angle", "distance"))
    fn, fp = t & ~p, p & ~t
    below = (d0 > cut / 6) & (d0 <= cut / CREASE_WINDOW)
    window = (d0 > cut / CREASE_WINDOW) & (d0 < cut * CREASE_WINDOW)
    sharp_near, shallow_near = fit & (d <= 0.6), ~fit & (a >= 20) & (a < 30) & (d <= 0.6)
    return {
        "FN at the faces' level (delta < cut/6)": fn & (d0 <= cut / 6),
        "FN below the window, two planes >= 30 deg, within 0.6 h": fn & below & sharp_near,
        "FN below the window, two planes >= 30 deg, beyond 0.6 h": fn & below & fit & (d > 0.6),
        "FN below the window, 20-30 deg crease within 0.6 h": fn & below & shallow_near,
        "FN below the window, no two-plane fit (corner, 3rd face, curved)": fn & below & ~fit & ~shallow_near,
        "FN in the window, the fit puts it beyond the band": fn & window & fit,
        "FN in the window, no fit, under the cut": fn & window & ~fit,
        "FP above the window (delta >= 1.5 cut)": fp & (d0 >= cut * CREASE_WINDOW),
        "FP in the window, within the band of a two-plane line": fp & window & fit,
        "FP in the window, no fit, over the cut": fp & window & ~fit,
    }


def labelled_share_by_angle(m: dict) -> list[tuple[str, int, float, float]]:
    """(angle bin, points within 0.3 h of a two-plane line, labelled share, median δ⁰/cut)."""
    out = []
    for a0, a1 in ANGLE_BINS:
        sel = (m["distance"] <= 0.3) & (m["angle"] >= a0) & (m["angle"] < a1) & (m["d0"] > m["cut"] / 6)
        if sel.any():
            out.append((f"{a0}-{a1}", int(sel.sum()), float(m["truth"][sel].mean()),
                        float(np.median(m["d0"][sel]) / m["cut"])))
    return out


def cross_half_f1(keys: np.ndarray, truth: np.ndarray, half: np.ndarray) -> float:
    """Mean F1 of a lookup classifier on ``keys`` (N, F) bins: each bin's labelled share is
    learnt on one half, the share threshold chosen there, and scored on the other half."""
    _, inv = np.unique(keys, axis=0, return_inverse=True)
    inv = inv.ravel()
    scores = []
    for train in (half, ~half):
        pos = np.bincount(inv[train], weights=truth[train].astype(float), minlength=inv.max() + 1)
        cnt = np.bincount(inv[train], minlength=inv.max() + 1)
        rate = pos / np.maximum(cnt, 1)

        def f1(mask, t):
            return 2 * (mask & t).sum() / max(mask.sum() + t.sum(), 1)

        best = max(np.linspace(0.05, 0.95, 37), key=lambda s: f1(rate[inv[train]] > s, truth[train]))
        test = ~train
        scores.append(f1(rate[inv[test]] > best, truth[test]))
    return float(np.mean(scores))


def local_bound(m: dict, points: np.ndarray) -> dict[str, float]:
    half = points[:, 0] < np.median(points[:, 0])
    lq = np.digitize(np.log(np.maximum(m["d0"], 1e-12) / m["cut"]), np.linspace(-3, 1.5, 16))
    aq = np.digitize(m["angle"], [20, 30, 40, 60])
    dq = np.digitize(np.where(np.isfinite(m["distance"]), m["distance"], 99), [0.3, 0.6, 1.0])
    return {"delta alone": cross_half_f1(lq[:, None], m["truth"], half),
            "delta + two-plane fit, angle, line distance":
                cross_half_f1(np.stack([lq, m["fit"].astype(int), aq, dq], 1), m["truth"], half)}


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("clouds", nargs="+", type=Path)
    ap.add_argument("--label", action="store_true", help="truth = the vertex property 'label' (cadset)")
    args = ap.parse_args(argv)
    for path in args.clouds:
        cloud = read_cloud(path)
        truth = truth_from_cloud(cloud, "label" if args.label else "color")
        m = measure(cloud.points, truth)
        tp = int((m["truth"] & m["pred"]).sum())
        f1 = 2 * tp / max(m["truth"].sum() + m["pred"].sum(), 1)
        print(f"== {path}: {len(truth)} points, {truth.mean():.1%} labelled, cut {m['cut'] / m['h']:.3f} h, "
              f"TP {tp} FN {(m['truth'] & ~m['pred']).sum()} FP {(m['pred'] & ~m['truth']).sum()} F1 {f1:.3f}")
        for kind, mask in error_kinds(m).items():
            print(f"   {kind:66s} {int(mask.sum()):6d}")
        print("   labelled share within 0.3 h of a two-plane line (angle, points, share, median delta/cut):")
        for row in labelled_share_by_angle(m):
            print("      {:>6s} deg {:6d} {:5.2f} {:5.2f}".format(*row))
        for name, value in local_bound(m, cloud.points).items():
            print(f"   local classifier, fitted on one half, scored on the other ({name}): {value:.3f}")


if __name__ == "__main__":
    main()
