"""The noise in the faces' planes (tangential), read from how regular the sampling is
(``face_edges='tangential'``).

Noise along a face's normal shows in the heights (:func:`featdet.levers.faces.face_noise`); noise in
the face's plane moves no height, only the sample: a Poisson-disk sample (cadset's, PCEDNet ABC's)
holds almost no pair much closer than ρ^-1/2, and in-plane noise makes close pairs.
:func:`tangential_noise` counts them on the faces fitted by :func:`featdet.levers.faces.face_planes`
and inverts the count with the most regular sample (the hexagonal lattice) under in-plane Gaussian
noise: an upper bound on the in-plane noise. A tiled run sums the counts of its cores
(:func:`tangential_counts`, :func:`tangential_bound`): the untiled figure is the reduction of one part.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import numpy as np

from .faces import _design
from .facelines import surface_tangents

#: The side of the hexagonal lattice of unit density, √(2/√3): the most regular sample of a
#: plane (no sample of density ρ has all its nearest pairs farther than this × ρ^-1/2).
HEX_SIDE = float(np.sqrt(2.0 / np.sqrt(3.0)))
#: The short-pair radius of :func:`tangential_noise`, in ρ^-1/2: half the lattice's side (a
#: Poisson-disk sample, cadset's and PCEDNet ABC's, holds almost no pair that close: its
#: closest pairs are ~0.6 ρ^-1/2).
SHORT_PAIR = 0.5 * HEX_SIDE


def _lattice_r2(reach: float = 18.0) -> np.ndarray:
    """Squared distances from a site of the unit-density hexagonal lattice to the others within
    ``reach``, shape (M,)."""
    m = int(reach / HEX_SIDE) + 2
    i, j = np.meshgrid(np.arange(-m, m + 1), np.arange(-m, m + 1))
    r2 = HEX_SIDE**2 * ((i + 0.5 * j) ** 2 + 0.75 * j**2).ravel()
    return r2[(r2 > 0) & (r2 <= reach * reach)]


def _i0e(z: np.ndarray) -> np.ndarray:
    """exp(−z) I₀(z) for z ≥ 0 (NumPy's I₀ overflows past ~700: there the asymptotic series)."""
    small = np.exp(-np.minimum(z, 500.0)) * np.i0(np.minimum(z, 500.0))
    zb = np.maximum(z, 500.0)
    big = (1.0 + 1.0 / (8.0 * zb) + 9.0 / (128.0 * zb * zb)) / np.sqrt(2.0 * np.pi * zb)
    return np.where(z < 500.0, small, big)


def disk_probability(r2: np.ndarray, var: np.ndarray, radius: float, nodes: int = 32) -> np.ndarray:
    """P(|r + Δ| < ``radius``) for a point at distance r from the centre (``r2`` = r²) and Δ a 2-D
    Gaussian of variance ``var`` an axis (the noncentral χ² of two degrees of freedom's CDF):
    ∫₀^radius (ρ / v) exp(−(ρ − r)² / 2v) · exp(−ρr / v) I₀(ρr / v) dρ, by Gauss–Legendre
    over ρ. Exact to round-off for r ≥ ``radius`` (the lattice's sites are ≥ 2 × it away) and
    for a Gaussian not much narrower than the disk; ``r2`` and ``var`` broadcast, and the result
    has their broadcast shape."""
    t, w = np.polynomial.legendre.leggauss(nodes)
    rho = 0.5 * radius * (t + 1.0)
    r = np.sqrt(np.asarray(r2, dtype=np.float64))[..., None]
    v = np.asarray(var, dtype=np.float64)[..., None]
    f = rho / v * np.exp(-((rho - r) ** 2) / (2.0 * v)) * _i0e(rho * r / v)
    return (f * (0.5 * radius * w)).sum(axis=-1)


def short_pair_ratio(sigma: np.ndarray | float, radius: float = SHORT_PAIR) -> np.ndarray:
    """The pairs closer than ``radius`` that the hexagonal lattice (the most regular sample)
    holds after in-plane Gaussian noise ``sigma`` an axis, over those of a uniformly random
    (Poisson) sample of the same density (lengths in ρ^-1/2, ρ the points per area).

    Two points' offsets differ by a 2-D Gaussian Δ of variance 2σ² an axis, so a clean pair at
    r lands within ``radius`` with probability P(|r + Δ| < radius) (:func:`disk_probability`);
    summed over the lattice's sites and divided by the Poisson expectation π radius².
    Increasing in σ, from 0 (σ = 0) towards 1 (σ ≫ 1); the sum reaches 18 ρ^-1/2,
    exact for σ up to ~3.

    Parameters
    ----------
    sigma : float or ndarray, shape (M,)
        In-plane noise an axis, in ρ^-1/2.
    radius : float
        In ρ^-1/2.

    Returns
    -------
    ndarray, shape (M,) (or () for a float ``sigma``)
    """
    s = np.maximum(np.asarray(sigma, dtype=np.float64), 1e-9)
    r2, count = np.unique(np.round(_lattice_r2(), 9), return_counts=True)  # the lattice's shells
    p = disk_probability(r2, 2.0 * s[..., None] ** 2, radius)
    return (p * count).sum(axis=-1) / (np.pi * radius**2)


@functools.lru_cache(maxsize=4)
def _ratio_model(radius: float) -> tuple[np.ndarray, np.ndarray]:
    """σ on a grid (in ρ^-1/2, to 3: where :func:`short_pair_ratio` is exact) and the ratio there."""
    grid = np.geomspace(1e-2, 3.0, 120)
    return grid, short_pair_ratio(grid, radius)


def closest_feet(x: np.ndarray, cen: np.ndarray, frame: np.ndarray, coef: np.ndarray,
                 iterations: int = 3) -> np.ndarray:
    """Each point's nearest point on its face (the quadric height field): the foot along the
    plane's normal, then ``iterations`` times the point's projection onto the tangent plane at
    the current foot, and that projection's foot. On a curved face this removes the part of the
    normal offset a plane-normal foot would leave in the plane. Arguments as
    :func:`featdet.levers.facelines.surface_tangents` (shapes (M, 3), (M, 3), (M, 3, 3), (M, 6));
    returns shape (M, 3)."""
    x = np.asarray(x, dtype=np.float64)
    p = x
    for _ in range(iterations):
        nrm, hgt = surface_tangents(p, cen, frame, coef)
        # hgt is p's height over the tangent plane at its foot; x's is that plus (x − p)·n.
        p = x - (hgt + np.einsum("mi,mi->m", x - p, nrm))[:, None] * nrm
    loc = np.einsum("mij,mj->mi", frame, p - cen)
    loc[:, 2] = np.einsum("mi,mi->m", coef, _design(loc[:, :2]))
    return cen + np.einsum("mji,mj->mi", frame, loc)


def tangential_noise(x: np.ndarray, face: np.ndarray, cen: np.ndarray, frm: np.ndarray, coef: np.ndarray,
                     rows: np.ndarray, radius: float = SHORT_PAIR) -> tuple[float, float, int]:
    """The most in-plane (tangential) noise the positions ``x`` can hold, read from how regular
    their nearest points on the faces are.

    Noise along a face's normal is what :func:`face_noise` reads; a displacement in the face's
    plane shows in no height, only in the sampling: a regular (Poisson-disk) sample has no pair
    much closer than ρ^-1/2 (ρ the points per area), and in-plane noise makes close pairs. Over
    the points whose whole kNN row lies on their own face, the row's pairs whose nearest points
    on the face (:func:`closest_feet`) lie within ``radius`` × ρ_i^-1/2 are counted, against the
    π radius² of a uniformly random sample: the ratio R (ρ_i = (k − 1) / (π r²), r the distance
    to the row's farthest foot, k the row's length; the median over the row). The σ at which the
    hexagonal lattice, the most regular sample, reaches R after in-plane Gaussian noise
    (:func:`short_pair_ratio`) bounds the in-plane noise from above: a less regular clean sample
    reaches R with less. Normal-only noise leaves R at the clean sample's (≈ 0 for Poisson-disk
    sampling); isotropic noise of σ raises it (the bound reads ~1.2 σ on cadset's noisy clouds).
    A uniformly random sample stays one under any noise: R ≈ 1 bounds nothing (∞).

    Parameters
    ----------
    x : ndarray, shape (N, 3)
        Positions (the input cloud's).
    face : ndarray of int, shape (N,)
        Each point's face, -1 for none.
    cen, frm, coef : ndarray, shapes (F, 3), (F, 3, 3), (F, 6)
        The faces' fits (:func:`face_planes`).
    rows : ndarray of int, shape (N, k)
        kNN rows, the point itself first (k ≥ 3).
    radius : float
        The short-pair radius, in ρ^-1/2.

    Returns
    -------
    bound : float
        The tangential noise bound, a length (∞ when the sample is as irregular as a random
        one; 0 when no pair is short).
    ratio : float
        R (NaN without an interior face point).
    points : int
        The interior face points read.
    """
    return tangential_bound([tangential_counts(x, face, cen, frm, coef, rows, radius)], radius)


class TangentialCounts(NamedTuple):
    """A part of a cloud's share of :func:`tangential_noise` (:func:`tangential_counts`): sums
    and gathered values, reduced over the parts by :func:`tangential_bound`."""

    short: int  # the short pairs counted
    rows: int  # the rows they were counted in (the interior face points with a scale)
    scales: np.ndarray  # those rows' ρ^-1/2, shape (rows,)
    points: int  # the interior face points read


def tangential_counts(x: np.ndarray, face: np.ndarray, cen: np.ndarray, frm: np.ndarray, coef: np.ndarray,
                      rows: np.ndarray, radius: float = SHORT_PAIR,
                      count: np.ndarray | None = None) -> TangentialCounts:
    """The short pairs of :func:`tangential_noise` over the interior face points among ``count``
    (a mask, shape (N,): a tile's core; default all), arguments as there. A counted point reads its
    row's points' feet and (for its scale's median) their own rows: a tile's core needs its rows'
    rows to be the whole cloud's (the filter's tiles certify more hops)."""
    face = np.asarray(face)
    k = rows.shape[1]
    empty = TangentialCounts(0, 0, np.zeros(0), 0)
    inner_mask = (face >= 0) & (face[rows] == face[:, None]).all(axis=1)
    inner = np.flatnonzero(inner_mask if count is None else inner_mask & count)
    if inner.size == 0 or k < 3:
        return empty
    # The interior points whose scale a counted one's median reads: the counted and their rows'.
    if count is None:
        read = inner
    else:
        near = np.zeros(face.size, dtype=bool)
        near[rows[inner].ravel()] = True
        read = np.flatnonzero(near & inner_mask)
    feet_of = np.zeros(face.size, dtype=bool)
    feet_of[rows[read].ravel()] = True
    on = np.flatnonzero(feet_of & (face >= 0))
    feet = np.zeros((face.size, 3))
    f = face[on]
    feet[on] = closest_feet(x[on], cen[f], frm[f], coef[f])
    del f, on

    def row_distances(ids):  # the feet's distances along the rows, shape (len(ids), k − 1)
        return np.linalg.norm(feet[rows[ids, 1:]] - feet[ids, None, :], axis=2)

    # In blocks (memory: the (M, k − 1, 3) differences are ~400 bytes a point in one piece).
    step = max(1, (1 << 22) // (3 * k))
    # ρ_i^-1/2 with ρ_i = (k−1) / (π r²) (r the row's farthest foot), so that a Poisson
    # sample's expected count in the disk radius × it is π radius² (π ρ r² is Gamma(k−1)).
    own = np.full(face.size, np.nan)
    for s in range(0, read.size, step):
        own[read[s : s + step]] = np.sqrt(np.pi * row_distances(read[s : s + step]).max(axis=1) ** 2 / (k - 1))
    # The median over the row: a point on a face's open rim (no other face beyond it) reads a
    # farthest foot twice as far, which would count its ordinary neighbours as short pairs.
    scale = np.empty(inner.size)
    short = 0
    for s in range(0, inner.size, step):
        ids = inner[s : s + step]
        sc = scale[s : s + step] = np.nanmedian(own[rows[ids]], axis=1)
        ok = sc > 0
        short += int(np.count_nonzero(row_distances(ids[ok]) < radius * sc[ok, None]))
    ok = scale > 0
    return TangentialCounts(short, int(np.count_nonzero(ok)), scale[ok], int(inner.size))


def tangential_bound(parts: list[TangentialCounts], radius: float = SHORT_PAIR) -> tuple[float, float, int]:
    """:func:`tangential_noise` of a cloud from its parts' :func:`tangential_counts` (a tiled
    run's cores): R is the short pairs' sum over the rows' sum (over π radius²), the scale the
    median of every part's gathered ones, so the parts give the whole's figures exactly.
    Returns (bound, ratio, points) as :func:`tangential_noise`."""
    used = sum(p.rows for p in parts)
    if used == 0:
        return float("inf"), float("nan"), 0
    ratio = float(sum(p.short for p in parts) / used / (np.pi * radius**2))
    points = sum(p.points for p in parts)
    grid, model = _ratio_model(float(radius))
    if ratio >= model[-1]:
        return float("inf"), ratio, int(points)
    sigma = float(np.interp(ratio, model, grid)) if ratio > 0 else 0.0
    scales = np.concatenate([p.scales for p in parts])
    return sigma * float(np.median(scales)), ratio, int(points)
