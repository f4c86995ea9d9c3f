"""The outcome of one detection run."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .params import ResolvedParams

#: Per-point label values, as written to ``scalar_label`` and returned by the API.
NON_FEATURE, FEATURE, BOUNDARY = 0, 1, 2


@dataclass
class Detection:
    """Per-point results of :func:`featdet.detect`.

    Attributes
    ----------
    feature : ndarray of bool, shape (N,)
        Feature points F found by the structure-to-detail algorithm.
    boundary : ndarray of bool, shape (N,)
        Boundary points F_b (B > boundary_threshold).
    saliency : ndarray of float32, shape (N,)
        The last saliency delta computed for each point.
    boundary_score : ndarray of float32, shape (N,)
        The boundary score B of each point, in [0, 1).
    normals : ndarray of float64, shape (N, 3)
        The normals used (estimated or from the input).
    normals_estimated : bool
        Whether ``normals`` were estimated (True) or taken from the input.
    params : ResolvedParams
        The parameters as resolved for this cloud (absolute lengths included).
    timings : dict of str to float
        Seconds spent in each stage.
    diagnostics : dict
        How sure the result is, for a user without ground truth: estimated noise,
        spacing variation, thin-wall and labelled shares, and plain-words warnings
        (:func:`featdet.diagnostics.diagnose`).
    """

    feature: np.ndarray
    boundary: np.ndarray
    saliency: np.ndarray
    boundary_score: np.ndarray
    normals: np.ndarray
    normals_estimated: bool
    params: ResolvedParams
    timings: dict[str, float] = field(default_factory=dict)
    diagnostics: dict = field(default_factory=dict)

    @property
    def labels(self) -> np.ndarray:
        """uint8 per point: 0 non-feature, 1 feature, 2 boundary (boundary wins)."""
        out = np.zeros(self.feature.shape[0], dtype=np.uint8)
        out[self.feature] = FEATURE
        out[self.boundary] = BOUNDARY
        return out

    @property
    def counts(self) -> dict[str, int]:
        labels = self.labels
        return {
            "points": int(labels.size),
            "feature": int(np.count_nonzero(labels == FEATURE)),
            "boundary": int(np.count_nonzero(labels == BOUNDARY)),
            "non_feature": int(np.count_nonzero(labels == NON_FEATURE)),
            "feature_or_boundary": int(np.count_nonzero(labels != NON_FEATURE)),
        }
