"""How sure a result is: figures a user without ground truth can read, and warnings.

Every :class:`featdet.result.Detection` carries a ``diagnostics`` dict (CLI ``--json``,
the service's results JSON) built by :func:`diagnose`:

- ``noise_spacings`` / ``noise_abs``: the estimated noise σ̂, in spacings and as a length
  (None when no lever uses it, e.g. the ``paper`` preset: it is then not estimated);
- ``spacing``: the spacing unit used (a length);
- ``spacing_variation``: the 90th over the 10th percentile of the local spacing (from each
  point's 16th neighbour): 1 for an even sampling, 1.3–1.5 for a random one, more where the
  density changes across the cloud;
- ``thin_wall_share``: the share of points whose neighbourhood holds two faces of a thin
  wall (``walls='split'``; :mod:`featdet.levers.sheets`);
- ``labelled_share``: the share of points labelled feature or boundary;
- ``denoising``: how the noisy cloud was denoised: ``'normal_filter'`` (the bilateral normal
  filter ran and the detection read the filtered cloud), ``'clip'`` (the noise-clipped
  projection: asked for with ``denoise_mode='clip'``, or the normal filter declined because
  the PCA normals scatter more than sin 15°, as on thin walls and small detail, where
  accuracy is lower), ``'slabs'`` (the filter declined and, with ``declined_walls='slabs'``,
  the points were moved onto the surfaces of whole regions, a thin wall's two faces apart:
  :func:`featdet.levers.slabs.slab_projected`), or None (nothing denoised: no noise found, or
  ``denoise`` 0);
- ``filtered_noise_spacings``: σ̂ of the filtered cloud, in spacings (0 = the filter left it
  reading clean, so the clean path decided; None when the filter did not run);
- ``normal_scatter``: the filter's gate value σ_r, the median difference of neighbouring
  PCA normals (the filter runs iff it is at most sin 15° ≈ 0.26; None when not tried);
- ``tangential_noise_spacings``: with ``face_edges`` on a cloud the filter ran on (or, with
  ``declined_lines``, one it declined: the slabs' surfaces), the noise measured in the fitted faces'
  planes, in spacings (:func:`featdet.levers.tangential.tangential_noise`, at most the noise along
  their normals; ~0 for noise along the normal only, about the normal
  noise for isotropic noise or a randomly sampled cloud); None when not measured;
- ``warnings``: plain sentences, one per figure outside what the defaults were tuned on.

The thresholds are those of the labelled data the defaults were chosen on: edge shares of
1–35 % (so > 30 % labelled is implausible for a CAD part, 0 % for anything with an edge),
noise up to ~0.5 spacings (beyond it the labelled 1-spacing edge bands drown), density
varying by < 2x.
"""

from __future__ import annotations

from typing import Any

import numpy as np

#: Above this share of labelled points a result is most likely over-labelled.
MAX_PLAUSIBLE_SHARE = 0.30
#: Estimated noise, in spacings, from which edges narrower than the noise are lost.
NOISE_WARNING = 0.5
#: Local spacing ratio (90th / 10th percentile) above which the density is called uneven.
SPACING_WARNING = 2.0


def spacing_variation(local: np.ndarray | None) -> float | None:
    """q90 / q10 of the per-point local spacings (N,); None when not available."""
    if local is None or local.size == 0:
        return None
    lo, hi = np.percentile(local, [10, 90])
    return float(hi / lo) if lo > 0 else None


def diagnose(*, n_points: int, labelled: int, spacing: float, noise: float | None,
             variation: float | None, wall_share: float | None, denoising: str | None = None,
             filtered_noise: float | None = None, filter_declined: bool = False,
             normal_scatter: float | None = None, tangential_noise: float | None = None) -> dict[str, Any]:
    """The ``diagnostics`` block of one detection.

    Parameters
    ----------
    n_points : int
        Points of the cloud.
    labelled : int
        Points labelled feature or boundary.
    spacing : float
        The spacing unit h (a length).
    noise : float or None
        Estimated noise σ̂ (a length); None when no lever needed it (not estimated).
    variation : float or None
        :func:`spacing_variation` of the cloud.
    wall_share : float or None
        Share of points on a thin wall (None when ``walls='off'``).
    denoising : str or None
        ``'normal_filter'``, ``'clip'``, ``'slabs'`` or None (nothing denoised).
    filtered_noise : float or None
        σ̂ of the filtered cloud (a length), when the normal filter ran.
    filter_declined : bool
        ``denoise_mode='normal_filter'`` was asked for and the filter's gate declined: a warning.
    normal_scatter : float or None
        The filter's gate value σ_r, when the filter was tried.
    tangential_noise : float or None
        The noise measured in the fitted faces' planes (a length), when measured.
    """
    share = labelled / max(n_points, 1)
    noise_sp = None if noise is None else (noise / spacing if spacing > 0 else 0.0)
    warnings = []
    if labelled == 0:
        warnings.append("No point was labelled. Either the shape has no sharp edge at this scale, or "
                        "its edges are weaker than the cut: try a smaller auto_alpha_factor or radius.")
    elif share > MAX_PLAUSIBLE_SHARE:
        warnings.append(f"{share * 100:.0f} % of the points are labelled; CAD parts have 1-35 % edge "
                        "points, so this result is most likely over-labelled (a curved or finely "
                        "detailed shape, or noise read as edges). Try a larger auto_alpha_factor.")
    if noise_sp is not None and noise_sp >= NOISE_WARNING:
        warnings.append(f"The estimated noise ({noise_sp:.2f} spacings) is close to the point spacing: "
                        "edges are located only to within the noise, and accuracy is low.")
    if filter_declined:
        warnings.append("The normal filter declined this cloud (its normals scatter more than a 30-degree "
                        "crease's faces differ: thin walls, small detail or strong curvature), so the noise "
                        "was only clipped: expect lower accuracy than on a cloud the filter takes.")
    if variation is not None and variation > SPACING_WARNING:
        warnings.append(f"The point density varies strongly across the cloud (local spacing varies "
                        f"{variation:.1f}x between dense and sparse parts): the radius, set in spacings, "
                        "is too small in the sparse parts and too large in the dense ones.")
    return {
        "noise_spacings": None if noise_sp is None else float(noise_sp),
        "noise_abs": None if noise is None else float(noise),
        "spacing": float(spacing),
        "spacing_variation": variation,
        "thin_wall_share": wall_share,
        "labelled_share": float(share),
        "denoising": denoising,
        "filtered_noise_spacings": None if filtered_noise is None else float(filtered_noise / spacing if spacing > 0 else 0.0),
        "normal_scatter": None if normal_scatter is None else float(normal_scatter),
        "tangential_noise_spacings": (None if tangential_noise is None
                                      else float(tangential_noise / spacing if spacing > 0 else 0.0)),
        "warnings": warnings,
    }
