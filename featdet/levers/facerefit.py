"""The faces' height fields refitted to the input positions (``face_edges_fit='input'``).

On a filtered cloud the normal filter rounds each face near an edge, so a face fitted to the filtered
positions tilts there and its face-pair lines lie ~0.24 spacings off (docs/method.md, fourteenth pass).
:func:`input_refit` keeps each face's frame and curvature and refits the linear part of its height field
(offset and tilt) to the input positions of its points, which carry only the noise;
:func:`input_refit_reference` is one face at a time by ``np.linalg.lstsq``.
"""

from __future__ import annotations

import numpy as np


def input_refit(points: np.ndarray, face: np.ndarray, centroids: np.ndarray, frames: np.ndarray,
                coefs: np.ndarray, keep_curvature: bool = True) -> np.ndarray:
    """``face_edges_fit='input'``: each face's height field refitted by least squares to the *input*
    positions of its points (``face`` ≥ 0: its members and the points that joined it), over the same
    plane (centroid and frame kept): with ``keep_curvature`` (the option's rule) only its linear part,
    the offset and tilt d u + e v + f, the curvature a u² + b uv + c v² kept from the face's own fit;
    else the whole quadric.

    The face projection fits each face to the filter's positions, which the filter rounds near an
    edge (a systematic displacement where the face meets the next one: where the line is read); the
    input positions carry only the noise, independent from point to point, so a face of n points is
    off by ~σ/√n there too. The curvature is what the filtered positions read better (their residual
    is ~half the input's noise): a whole quadric refitted to the inputs tilts over a curved strip
    (docs/method.md, fourteenth pass). Solved from the normal equations in coordinates scaled per face
    (well conditioned); a face whose scaled system is still singular (its points on a line, or fewer
    than the terms) takes the minimum-norm least squares, as :func:`input_refit_reference` does for
    every face.

    Parameters
    ----------
    points : ndarray, shape (N, 3)
        The input positions.
    face : ndarray of int, shape (N,)
        Each point's face, -1 for none.
    centroids, frames, coefs : ndarray, shapes (F, 3), (F, 3, 3), (F, 6)
        The faces' fits (:func:`featdet.levers.faces.face_planes`).
    keep_curvature : bool
        Refit the linear terms only (True) or the whole quadric.

    Returns
    -------
    ndarray, shape (F, 6)
        The refitted coefficients (a face without points keeps its own).
    """
    x = np.asarray(points, dtype=np.float64)
    out = np.array(coefs, dtype=np.float64, copy=True)
    nf = centroids.shape[0]
    on = np.flatnonzero(face >= 0)
    if nf == 0 or on.size == 0:
        return out
    f = face[on]
    loc = np.einsum("mij,mj->mi", frames[f], x[on] - centroids[f])
    first = 3 if keep_curvature else 0  # the terms refitted: (u², uv, v²,) u, v, 1
    w = loc[:, 2] - (np.einsum("mi,mi->m", out[f, :3], height_terms(loc[:, 0], loc[:, 1])[:, :3]) if keep_curvature else 0.0)
    count = np.bincount(f, minlength=nf)
    # Per-face scale s (RMS in-plane radius): u = s u', so a' = a / s², d' = d / s, f' = f.
    scale = np.sqrt(np.bincount(f, weights=(loc[:, :2] ** 2).sum(axis=1), minlength=nf) / np.maximum(count, 1))
    scale = np.where(scale > 0, scale, 1.0)
    design = height_terms(loc[:, 0] / scale[f], loc[:, 1] / scale[f])[:, first:]
    m = design.shape[1]
    normal = np.zeros((nf, m, m))
    for i in range(m):
        for j in range(i, m):
            normal[:, i, j] = normal[:, j, i] = np.bincount(f, weights=design[:, i] * design[:, j], minlength=nf)
    rhs = np.stack([np.bincount(f, weights=design[:, i] * w, minlength=nf) for i in range(m)], axis=1)
    unscale = np.stack([scale**-2, scale**-2, scale**-2, scale**-1, scale**-1, np.ones_like(scale)], axis=1)[:, first:]
    good = count >= m
    good[good] = np.linalg.cond(normal[good]) < REFIT_CONDITION
    if good.any():
        out[good, first:] = np.linalg.solve(normal[good], rhs[good][:, :, None])[:, :, 0] * unscale[good]
    for j in np.flatnonzero(~good & (count > 0)):  # rare: the minimum-norm solution
        out[j] = _refit_one(x[on[f == j]], centroids[j], frames[j], out[j], keep_curvature)
    return out


def height_terms(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """The quadric's terms (u², uv, v², u, v, 1), shape (M, 6)."""
    return np.stack([u * u, u * v, v * v, u, v, np.ones_like(u)], axis=1)


def _refit_one(q: np.ndarray, cen: np.ndarray, frame: np.ndarray, coef: np.ndarray, keep_curvature: bool) -> np.ndarray:
    """One face's :func:`input_refit` by minimum-norm least squares (``np.linalg.lstsq``) of its input
    positions ``q`` (M, 3)."""
    loc = (q - cen) @ frame.T
    terms = height_terms(loc[:, 0], loc[:, 1])
    out = np.array(coef, dtype=np.float64, copy=True)
    if keep_curvature:
        out[3:] = np.linalg.lstsq(terms[:, 3:], loc[:, 2] - terms[:, :3] @ out[:3], rcond=None)[0]
    else:
        out[:] = np.linalg.lstsq(terms, loc[:, 2], rcond=None)[0]
    return out


#: Largest condition number of a face's scaled normal equations solved directly by
#: :func:`input_refit` (the rest: least squares); scaled, a face of any spread reads ~1–100.
REFIT_CONDITION = 1e8


def input_refit_reference(points: np.ndarray, face: np.ndarray, centroids: np.ndarray, frames: np.ndarray,
                          coefs: np.ndarray, keep_curvature: bool = True) -> np.ndarray:
    """:func:`input_refit` one face at a time, by least squares of the face's input positions in its frame."""
    out = np.array(coefs, dtype=np.float64, copy=True)
    x = np.asarray(points, dtype=np.float64)
    for j in range(centroids.shape[0]):
        ids = np.flatnonzero(face == j)
        if ids.size:
            out[j] = _refit_one(x[ids], centroids[j], frames[j], coefs[j], keep_curvature)
    return out
