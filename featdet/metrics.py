"""Evaluation metrics (Section 4.3) and ground truth from labelled clouds.

Pre = TP/(TP+FP), Rec = TP/(TP+FN), F1 = 2·Pre·Rec/(Pre+Rec), IoU = TP/(TP+FP+FN)
(the paper prints TP/(TP+FP), a typo), and the Matthews correlation coefficient,
which PCEDNet reports. A ratio whose denominator is 0 is reported as 0.
"""

from __future__ import annotations

import math

import numpy as np

from .cloud import PointCloud
from .errors import FeatdetError

#: PCEDNet colours: white is a non-edge point, any other colour an edge point.
WHITE = (255, 255, 255)


def confusion(pred: np.ndarray, truth: np.ndarray) -> tuple[int, int, int, int]:
    """(TP, FP, TN, FN) of boolean predictions against boolean truth, both (N,)."""
    pred = np.asarray(pred, dtype=bool)
    truth = np.asarray(truth, dtype=bool)
    if pred.shape != truth.shape:
        raise ValueError(f"prediction has shape {pred.shape}, truth {truth.shape}")
    tp = int(np.count_nonzero(pred & truth))
    fp = int(np.count_nonzero(pred & ~truth))
    fn = int(np.count_nonzero(~pred & truth))
    tn = int(pred.size - tp - fp - fn)
    return tp, fp, tn, fn


def _ratio(num: float, den: float) -> float:
    return float(num / den) if den else 0.0


def score(pred: np.ndarray, truth: np.ndarray) -> dict[str, float | int]:
    """Pre, Rec, IoU, F1, MCC and the confusion counts.

    Returns
    -------
    dict
        ``tp fp tn fn`` (int) and ``precision recall iou f1 mcc`` (float).
    """
    tp, fp, tn, fn = confusion(pred, truth)
    precision = _ratio(tp, tp + fp)
    recall = _ratio(tp, tp + fn)
    f1 = _ratio(2 * precision * recall, precision + recall)
    iou = _ratio(tp, tp + fp + fn)
    den = math.sqrt(float(tp + fp) * (tp + fn) * (tn + fp) * (tn + fn))
    mcc = _ratio(tp * tn - fp * fn, den)
    return {
        "tp": tp, "fp": fp, "tn": tn, "fn": fn,
        "precision": precision, "recall": recall, "iou": iou, "f1": f1, "mcc": mcc,
    }


def truth_from_colors(red, green, blue) -> np.ndarray:
    """PCEDNet-style labels: any non-white colour marks a feature point."""
    red, green, blue = (np.asarray(c) for c in (red, green, blue))
    return ~((red == WHITE[0]) & (green == WHITE[1]) & (blue == WHITE[2]))


def truth_from_cloud(cloud: PointCloud, truth: str) -> np.ndarray:
    """Ground truth (N,) bool from a cloud's properties.

    Parameters
    ----------
    cloud : PointCloud
    truth : str
        ``"color"`` for PCEDNet colours (``red green blue``, non-white = feature),
        otherwise the name of a vertex property (nonzero = feature).
    """
    props = cloud.properties
    if truth in ("color", "colour"):
        missing = [c for c in ("red", "green", "blue") if c not in props]
        if missing:
            raise FeatdetError(
                f"ground truth 'color' needs red, green and blue properties; missing {', '.join(missing)}"
            )
        return truth_from_colors(props["red"], props["green"], props["blue"])
    if truth not in props:
        names = ", ".join(props) or "none"
        raise FeatdetError(f"ground-truth property {truth!r} is not in the cloud (properties: {names})")
    values = np.asarray(props[truth])
    if values.dtype.kind not in "biuf":
        raise FeatdetError(f"ground-truth property {truth!r} must be numeric, got {values.dtype}")
    return values != 0
