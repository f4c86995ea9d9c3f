"""Which of a labelled cloud's errors are its band and which its lines: ``python bench/band_errors.py GT.ply``.

``GT.ply``: a truth file (e.g. ``shared/data/pcednet/shrec/GT/04.ply``; a competitor's output file would be
read as the truth). ``--truth label`` for cadset's labels (default ``color``, PCEDNet's). δ⁰ is read as
``Detection.saliency``, which it is with ``rounds`` 1 (the defaults).

For one labelled cloud (PCEDNet's ``color`` labels or cadset's ``label``), the defaults' labels and
the plain cut's (``crease_band`` 0, ``smooth_residual`` 0, ``feature_support`` 0) against the truth:
the labelled shares and the best F1 a labelling of the defaults' size could reach; the false positives
by their distance to the nearest labelled point and the misses by theirs to the nearest detection (in
spacings h), with the F1 the errors within 1.5 h (the band: its width, its offset, which rows) and
beyond (whole lines) would give back; the false positives by δ⁰ against the cut and by the stage that
labelled them (the cut, or the crease rules); the labelled share of each δ⁰ bin and the best single
threshold on δ⁰; the local spacing (the mean nearest-neighbour distance over each point's 20
neighbours) at labelled points and elsewhere; and the distance from each labelled point to a parallel
labelled row (two creases closer than the ball). The sixteenth pass (docs/method.md, "SHREC's tuning
cloud") was measured with this on shrec/04, 11 and 15.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import featdet  # noqa: E402
from featdet.io import read_cloud  # noqa: E402
from featdet.levers.creases import CREASE_WINDOW  # noqa: E402
from featdet.metrics import truth_from_cloud  # noqa: E402

NEAR = 1.5  # spacings h: an error this close to the other band is the band's (width, offset, rows)
RAW = {"crease_band": 0.0, "smooth_residual": 0.0, "feature_support": 0}
DELTA_BINS = [(0.0, 0.5), (0.5, 1 / CREASE_WINDOW), (1 / CREASE_WINDOW, 1.0), (1.0, CREASE_WINDOW),
              (CREASE_WINDOW, 3.0), (3.0, np.inf)]
DIST_BINS = [(0.0, 0.5), (0.5, 1.0), (1.0, NEAR), (NEAR, 3.0), (3.0, np.inf)]


def f1(tp: int, fp: int, fn: int) -> float:
    return 2 * tp / max(2 * tp + fp + fn, 1)


def parallel_rows(points: np.ndarray, truth: np.ndarray, h: float, reach: float = 4.0) -> np.ndarray:
    """Distance (h) from each labelled point to the nearest labelled point off its own row: across the
    row's direction (its 6 nearest labelled points' principal axis), at least 0.3 h away; inf if none
    within ``reach`` h. Shape (n_labelled,)."""
    ti = np.flatnonzero(truth)
    tree = cKDTree(points[ti])
    _, rows = tree.query(points[ti], min(6, ti.size))
    out = np.full(ti.size, np.inf)
    for a, i in enumerate(ti):
        q = points[ti[rows[a]]] - points[ti[rows[a]]].mean(axis=0)
        axis = np.linalg.eigh(q.T @ q)[1][:, 2]
        d = points[ti[tree.query_ball_point(points[i], reach * h)]] - points[i]
        dist = np.linalg.norm(d, axis=1)
        across = (dist > 0.3 * h) & (np.abs(d @ axis) < 0.35 * dist)
        if across.any():
            out[a] = dist[across].min() / h
    return out


def report(points: np.ndarray, truth: np.ndarray) -> None:
    det, raw = featdet.detect(points), featdet.detect(points, RAW)
    h, cut = det.params.spacing, det.params.saliency_threshold_abs
    pred, cut_pred, rel = det.labels != 0, raw.labels != 0, raw.saliency / cut
    tp, fp, fn = int((pred & truth).sum()), int((pred & ~truth).sum()), int((truth & ~pred).sum())
    to_truth = cKDTree(points[truth]).query(points)[0] / h
    to_pred = cKDTree(points[pred]).query(points)[0] / h
    fpm, fnm = pred & ~truth, truth & ~pred
    fp_near, fn_near = int((fpm & (to_truth < NEAR)).sum()), int((fnm & (to_pred < NEAR)).sum())
    print(f"{points.shape[0]} points, h {h:.4g}, cut {cut / h:.3f} h; labelled: ours {pred.mean():.3f}, "
          f"truth {truth.mean():.3f}; F1 {f1(tp, fp, fn):.3f} "
          f"(P {tp / max(tp + fp, 1):.3f}, R {tp / max(tp + fn, 1):.3f})")
    print(f"  best F1 of a labelling our size: {2 * min(pred.sum(), truth.sum()) / (pred.sum() + truth.sum()):.3f}")
    print(f"  FP {fp}: within {NEAR} h of a label {fp_near}; FN {fn}: within {NEAR} h of a detection {fn_near}")
    print(f"  F1 with the band's errors fixed {f1(tp + fn_near, fp - fp_near, fn - fn_near):.3f}, "
          f"with the whole lines' fixed {f1(tp + fn - fn_near, fp_near, fn_near):.3f}")
    for lo, hi in DIST_BINS:
        m = fpm & (to_truth >= lo) & (to_truth < hi)
        n = fnm & (to_pred >= lo) & (to_pred < hi)
        print(f"  {lo:.1f}-{hi:.1f} h: FP {m.sum():6d} (the cut's {int((m & cut_pred).sum()):6d}, "
              f"the crease rules' {int((m & ~cut_pred).sum()):6d}); "
              f"FN {n.sum():6d} (the cut had {int((n & cut_pred).sum())})")
    o = np.argsort(-rel, kind="stable")
    hits = np.cumsum(truth[o])
    best = np.argmax(2 * hits / (np.arange(1, o.size + 1) + truth.sum()))
    best_f1 = 2 * hits[best] / (best + 1 + truth.sum())
    print(f"  best single threshold on δ⁰: F1 {best_f1:.3f} at {rel[o[best]]:.2f} cut")
    for lo, hi in DELTA_BINS:
        m = (rel >= lo) & (rel < hi)
        print(f"  δ⁰/cut {lo:.2f}-{hi:.2f}: {m.sum():6d} points, labelled {(m & truth).sum() / max(m.sum(), 1):.2f}, "
              f"detected {int((m & pred).sum()):6d}, FP {int((m & fpm).sum()):6d}, FN {int((m & fnm).sum()):6d}")
    d, idx = cKDTree(points).query(points, 20)
    local = d[:, 1][idx].mean(axis=1) / h
    print(f"  local spacing / h (median): labelled {np.median(local[truth]):.2f}, unlabelled "
          f"{np.median(local[~truth]):.2f}, FP {np.median(local[fpm]):.2f}")
    sep = parallel_rows(points, truth, h)
    fin = sep[np.isfinite(sep)]
    print(f"  labelled points with a parallel labelled row within 4 h: {fin.size} of {sep.size}; distance "
          f"quantiles 10/25/50/75/90 % {np.round(np.quantile(fin, [.1, .25, .5, .75, .9]), 2) if fin.size else '-'} h")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("cloud")
    ap.add_argument("--truth", default="color", choices=["color", "label"])
    args = ap.parse_args(argv)
    cloud = read_cloud(args.cloud)
    report(cloud.points, truth_from_cloud(cloud, args.truth).astype(bool))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
