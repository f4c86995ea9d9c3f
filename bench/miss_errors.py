"""Where the defaults' errors lie against the truth band: ``python bench/miss_errors.py [--sets cad_clean,shrec] [--fold tune]``.

For each labelled noise-free cloud of the chosen sets and fold (``bench/accuracy.py``'s loaders and
folds), the false negatives split by their distance to the nearest detection (< 1.5 h: a band-edge
miss; else a whole missed edge) and the false positives by their distance to the nearest labelled
point (< 1.5 h: band width or offset; else far), with the F1 each class would give back if it were
fixed; the missed points near a detection by the shape of the truth within 3 h (one line, two lines
in a plane, a 3-D corner) and by δ⁰ against the cut; and the detection rate by depth inside or
distance outside the truth band. The ninth pass (docs/method.md) was measured with this.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

import featdet  # noqa: E402
from accuracy import FOLD_OF, load_clouds  # noqa: E402
from featdet.levers.creases import CREASE_WINDOW  # noqa: E402

NEAR = 1.5  # spacings h: a miss or a false positive this close to the other band is a band-edge error
REL_BINS = [("<= cut/2", 0.0, 0.5), ("cut/2-cut/1.5", 0.5, 1 / CREASE_WINDOW), ("window", 1 / CREASE_WINDOW, CREASE_WINDOW),
            (">= 1.5 cut", CREASE_WINDOW, np.inf)]
DEPTH_BINS = [(-3.0, -1.5), (-1.5, -1.0), (-1.0, 0.0), (0.0, 1.0), (1.0, 1.5), (1.5, 3.0)]


def _f1(tp, fp, fn):
    return 2 * tp / max(2 * tp + fp + fn, 1)


def truth_shape(points, truth, rows, h):
    """'line', 'planar' (two lines in a plane, or close parallel ones) or 'corner' (3-D): the spread of
    the labelled points within 3 h of each of ``rows``."""
    ti = np.flatnonzero(truth)
    tree = cKDTree(points[ti])
    out = []
    for js in tree.query_ball_point(points[rows], 3.0 * h):
        q = points[ti[js]] - points[ti[js]].mean(axis=0)
        w = np.sort(np.linalg.eigvalsh(q.T @ q / len(js)))[::-1]
        out.append("line" if w[1] < 0.1 * w[0] else ("planar" if w[2] < 0.05 * w[0] else "corner"))
    return np.array(out)


def cloud_errors(points, truth):
    det = featdet.detect(points)
    raw = featdet.detect(points, {"crease_band": 0.0, "smooth_residual": 0.0, "feature_support": 0})
    h, cut = det.params.spacing, det.params.saliency_threshold_abs
    pred, rel = det.labels != 0, raw.saliency / cut
    tp, fp, fn = int((truth & pred).sum()), int((pred & ~truth).sum()), int((truth & ~pred).sum())
    fni, fpi = np.flatnonzero(truth & ~pred), np.flatnonzero(pred & ~truth)
    dfn = cKDTree(points[pred]).query(points[fni])[0] / h if pred.any() else np.full(fni.size, np.inf)
    dfp = cKDTree(points[truth]).query(points[fpi])[0] / h
    out = {"f1": _f1(tp, fp, fn), "errors": fp + fn}
    for name, n, fixed in (("FN near", (dfn < NEAR).sum(), lambda n: _f1(tp + n, fp, fn - n)),
                           ("FN far", (dfn >= NEAR).sum(), lambda n: _f1(tp + n, fp, fn - n)),
                           ("FP near", (dfp < NEAR).sum(), lambda n: _f1(tp, fp - n, fn)),
                           ("FP far", (dfp >= NEAR).sum(), lambda n: _f1(tp, fp - n, fn))):
        out[name] = (int(n), fixed(int(n)) - out["f1"])
    near = fni[dfn < NEAR]
    shape = truth_shape(points, truth, near, h) if near.size else np.zeros(0, str)
    for s in ("line", "planar", "corner"):
        for label, lo, hi in REL_BINS:
            out[f"FN near, {s}, {label}"] = int(((shape == s) & (rel[near] > lo) & (rel[near] <= hi)).sum())
    # depth inside the band (negative: distance to the nearest unlabelled point) or outside (distance to a label)
    signed = np.where(truth, -cKDTree(points[~truth]).query(points)[0], cKDTree(points[truth]).query(points)[0]) / h
    for lo, hi in DEPTH_BINS:
        m = (signed >= lo) & (signed < hi)
        out[f"depth {lo:+.1f}..{hi:+.1f}"] = (int(m.sum()), int((m & pred).sum()))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sets", default="cad_clean,shrec")
    ap.add_argument("--fold", default="tune", choices=["tune", "validate", "all"])
    args = ap.parse_args(argv)
    sets = args.sets.split(",")
    for set_name in sets:
        rows = [cloud_errors(p, t.astype(bool)) for s, n, p, t, _ in load_clouds(0, sets=[set_name])
                if s == set_name and args.fold in ("all", FOLD_OF[(s, n)])]
        if not rows:
            continue
        errors = sum(r["errors"] for r in rows)
        print(f"== {set_name} ({args.fold}): {len(rows)} clouds, mean F1 {np.mean([r['f1'] for r in rows]):.3f}")
        for key in ("FN near", "FN far", "FP near", "FP far"):
            n = sum(r[key][0] for r in rows)
            print(f"  {key:8s} {n:7d} ({n / errors:.1%} of the errors), mean F1 gain if fixed {np.mean([r[key][1] for r in rows]):+.3f}")
        for key in rows[0]:
            if key.startswith("FN near,"):
                print(f"  {key:40s} {sum(r[key] for r in rows):7d}")
        for key in rows[0]:
            if key.startswith("depth"):
                n, d = sum(r[key][0] for r in rows), sum(r[key][1] for r in rows)
                print(f"  {key} h: {n:7d} points, detected {d / max(n, 1):.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
