"""A clipped cloud's cut raised against its own faces' saliency (``declined_cut='faces'``).

On a noisy cloud the normal filter declines and the whole-region slabs decline too (the clip
runs), the first-round saliency δ⁰ of a curved part is unimodal: its few edges (1–2 % of the
points) make no mode of their own, and Otsu's cut lands inside the faces' mode, labelling noise on
smooth faces far from any edge (docs/method.md, thirteenth and fifteenth passes). The slabs'
surfaces, fitted on every declined cloud for the wall-share gate, tell which points are surely
on a face: those whose whole normal row lies on one surface (:func:`face_interior`). Their δ⁰ is
the null, what a face point's saliency looks like on this cloud, at its noise and curvature.

The cloud is read as a mixture (:func:`null_mixture_cut`): E edge points and N − E face points
distributed as the null. Above a cut c it holds A(c) points, of which (N − E)·F(c) are expected
face points (F the null's survival), so the edges above it are TP(c) = A(c) − (N − E)·F(c); E is
the largest such excess (a fixed point), and the cut maximises the estimated F1 2·TP / (A + E).
No coefficient. The caller only ever raises its cut with it (:func:`featdet.stages.auto_cut`).

:func:`null_mixture_cut` is vectorised over the sorted values; :func:`null_mixture_cut_reference`
is the per-candidate loop the tests hold it to. Memory: a sorted copy of the values (8 B a point) and
two float64 arrays over the candidates (at most half the points: 8 B a point), beside the caller's.
"""

from __future__ import annotations

import numpy as np

#: The fixed point of E is reached when an iteration moves it by less than this many points.
E_TOLERANCE = 1e-6
#: Iterations of the fixed point at most (the map is a contraction of slope F(c) < 1 at its
#: maximiser; in practice it settles in a handful).
E_ITERATIONS = 1000


def face_interior(face: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """The points whose whole row lies on one surface: the null of :func:`null_mixture_cut`.

    Parameters
    ----------
    face : ndarray of int, shape (N,)
        The surface each point lies on (-1: none; the slabs' ``info['face']``,
        :func:`featdet.levers.slabs.slab_projected`).
    rows : ndarray of int, shape (N, k)
        kNN rows, the point itself first (the normals' ``k_normals`` + 1 rows).

    Returns
    -------
    ndarray of bool, shape (N,)
    """
    face = np.asarray(face)
    rows = np.asarray(rows)
    if rows.shape[0] == 0:
        return np.zeros(0, dtype=bool)
    own = face[rows[:, 0]] if rows.shape[1] else face
    out = own >= 0
    for j in range(rows.shape[1]):  # a column at a time: no (N, k) gather held
        out &= face[rows[:, j]] == own
    return out


def _survival(sorted_values: np.ndarray, cuts: np.ndarray) -> np.ndarray:
    """#{values > c} for each c of ``cuts`` (``sorted_values`` ascending)."""
    return sorted_values.size - np.searchsorted(sorted_values, cuts, side="right")


def null_mixture_cut(values: np.ndarray, null: np.ndarray) -> tuple[float | None, float]:
    """The cut of ``values`` that maximises the F1 estimated against the ``null`` sample.

    Parameters
    ----------
    values : ndarray, shape (N,)
        Every point's saliency (the values the cut labels: a point is a feature iff above it).
    null : ndarray, shape (M,)
        The saliency of points known to be non-edge (a subset of ``values``' points).

    Returns
    -------
    cut : float or None
        The cloud's value c, among those above its median, that maximises 2·TP(c) / (A(c) + E),
        with A(c) = #{values > c}, F(c) = (#{null > c} + 1) / (M + 1) (the +1: an unseen null
        value may exceed any cut), TP(c) = A(c) − (N − E)·F(c); None without values or null.
    edges : float
        E, the least fixed point of E = max_c TP(c) over the same cuts (0 without a null). Below the
        median the +1 of F reads the lowest cuts' near-total counts as an excess of about
        N / (M + 1), which the fixed point compounds (its slope F → 1 there); above it F is ~1/2 or less.
    """
    v = np.sort(np.asarray(values, dtype=np.float64).ravel())
    z = np.sort(np.asarray(null, dtype=np.float64).ravel())
    n, m = v.size, z.size
    if n == 0 or m == 0:
        return None, 0.0
    # The candidates are the sorted values above the median, ties included (a tie repeats its
    # cut's figures, and argmax keeps the first): a view of the sorted copy, no unique copy.
    cuts = v[np.searchsorted(v, float(np.median(v)), side="right"):]
    if cuts.size == 0:
        return None, 0.0
    above = _survival(v, cuts).astype(np.float64)
    tail = (_survival(z, cuts) + 1.0) / (m + 1.0)
    edges = _fixed_edges(above, tail, n)
    tp = above - (n - edges) * tail
    denominator = above + edges
    f1 = np.where(denominator > 0, 2.0 * tp / np.maximum(denominator, 1e-300), -np.inf)
    return float(cuts[int(np.argmax(f1))]), edges


def _fixed_edges(above: np.ndarray, tail: np.ndarray, n: int) -> float:
    """E = max_c (A(c) − (N − E)·F(c)), iterated from E = 0 (the least fixed point; the map is
    increasing in E and bounded by N)."""
    edges = 0.0
    for _ in range(E_ITERATIONS):
        new = float(np.clip(np.max(above - (n - edges) * tail), 0.0, n))
        if abs(new - edges) < E_TOLERANCE:
            return new
        edges = new
    return edges


def null_mixture_cut_reference(values: np.ndarray, null: np.ndarray) -> tuple[float | None, float]:
    """:func:`null_mixture_cut` by a plain loop over every candidate cut (slow; for the tests)."""
    values = [float(x) for x in np.asarray(values).ravel()]
    null = [float(x) for x in np.asarray(null).ravel()]
    n, m = len(values), len(null)
    if n == 0 or m == 0:
        return None, 0.0
    median = float(np.median(values))
    cuts = sorted(c for c in set(values) if c > median)
    if not cuts:
        return None, 0.0

    def counts(c):
        return sum(1 for x in values if x > c), (sum(1 for x in null if x > c) + 1.0) / (m + 1.0)

    table = [(c, *counts(c)) for c in cuts]
    edges = 0.0
    for _ in range(E_ITERATIONS):
        new = min(max(max(a - (n - edges) * f for _, a, f in table), 0.0), float(n))
        if abs(new - edges) < E_TOLERANCE:
            edges = new
            break
        edges = new
    best, best_f1 = None, -np.inf
    for c, a, f in table:
        f1 = 2.0 * (a - (n - edges) * f) / (a + edges) if a + edges > 0 else -np.inf
        if f1 > best_f1:
            best, best_f1 = c, f1
    return best, edges
