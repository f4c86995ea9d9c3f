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
is the per-candidate loop the tests hold it to. Memory, beside the caller's δ⁰: a sorted copy of the
values (8 B a point), the null's values (the caller's gather, sorted in place: 8 B a null point), two int32
counts over the candidates (at most half the points: 4 B a point) and ``CHUNK`` candidates' float64
figures (a few MB whatever N): ~17.7 B a point measured at 4M points, 60 % of them in the null
(``bench/nullcutmem.py``; docs/benchmarks.md).
"""

from __future__ import annotations

import numpy as np

#: The fixed point of E is reached when an iteration moves it by less than this many points.
E_TOLERANCE = 1e-6
#: Iterations of the fixed point at most (the map is a contraction of slope F(c) < 1 at its
#: maximiser; in practice it settles in a handful).
E_ITERATIONS = 1000


def face_interior(face: np.ndarray, rows: np.ndarray, points: np.ndarray | None = None) -> np.ndarray:
    """The points whose whole row lies on one surface: the null of :func:`null_mixture_cut`.

    Parameters
    ----------
    face : ndarray of int, shape (P,)
        The surface each point lies on (-1: none; the slabs' ``info['face']``,
        :func:`featdet.levers.slabs.slab_projected`).
    rows : ndarray of int, shape (N, k)
        kNN rows of the points ``points`` (indices into ``face``).
    points : ndarray of int, shape (N,), optional
        The point each row is of (default: row i is point i, N = P). A row's own face is read
        here, not from its first column: with duplicate points the query may put a duplicate first.

    Returns
    -------
    ndarray of bool, shape (N,)
    """
    face = np.asarray(face)
    rows = np.asarray(rows)
    if rows.shape[0] == 0:
        return np.zeros(0, dtype=bool)
    own = face[np.arange(rows.shape[0]) if points is None else np.asarray(points)]
    out = own >= 0
    for j in range(rows.shape[1]):  # a column at a time: no (N, k) gather held
        out &= face[rows[:, j]] == own
    return out


def _sorted(x, overwrite: bool) -> np.ndarray:
    """``x`` as float64, flat and ascending: sorted in place when converting it made a copy or
    ``overwrite`` allows it, else a sorted copy."""
    x = np.asarray(x)
    y = np.asarray(x, dtype=np.float64).ravel()
    if overwrite or not np.may_share_memory(y, x):
        y.sort()
        return y
    return np.sort(y)


#: Candidate cuts handled at a time: the float64 figures of a chunk are its only temporaries.
CHUNK = 1 << 16


def _survival(sorted_values: np.ndarray, cuts: np.ndarray, dtype=np.int64) -> np.ndarray:
    """#{values > c} for each c of ``cuts`` (``sorted_values`` ascending), as ``dtype``, searched
    ``CHUNK`` cuts at a time (no int64 array over every cut beside a narrower ``dtype``)."""
    out = np.empty(cuts.size, dtype=dtype)
    for i in range(0, cuts.size, CHUNK):
        out[i: i + CHUNK] = np.searchsorted(sorted_values, cuts[i: i + CHUNK], side="right")
    np.subtract(sorted_values.size, out, out=out)
    return out


def _sorted_median(v: np.ndarray) -> float:
    """``np.median`` of the ascending ``v`` (non-empty) without its partitioned copy: the middle value,
    or the mean of the two middle ones as ``np.mean`` computes it; NaN when ``v`` holds one (last)."""
    n = v.size
    if np.isnan(v[-1]):
        return float("nan")
    if n % 2:
        return float(v[n // 2])
    return float(np.mean(v[n // 2 - 1: n // 2 + 1]))


def null_mixture_cut(values: np.ndarray, null: np.ndarray,
                     overwrite_null: bool = False) -> tuple[float | None, float]:
    """The cut of ``values`` that maximises the F1 estimated against the ``null`` sample.

    Parameters
    ----------
    values : ndarray, shape (N,)
        Every point's saliency (the values the cut labels: a point is a feature iff above it).
    null : ndarray, shape (M,)
        The saliency of points known to be non-edge (a subset of ``values``' points).
    overwrite_null : bool
        Sort ``null`` in place when it is a float64 array (the caller's temporary gather), no copy.

    Returns
    -------
    cut : float or None
        The cloud's value c, among those above its median, that maximises 2·TP(c) / (A(c) + E),
        with A(c) = #{values > c}, F(c) = (#{null > c} + 1) / (M + 1) (the +1: an unseen null
        value may exceed any cut), TP(c) = A(c) − (N − E)·F(c); None without values or null, or when
        no candidate's F1 is finite (A(c) + E = 0 at every one: no value above a cut, no excess).
    edges : float
        E, the least fixed point of E = max_c TP(c) over the same cuts (0 without a null). Below the
        median the +1 of F reads the lowest cuts' near-total counts as an excess of about
        N / (M + 1), which the fixed point compounds (its slope F → 1 there); above it F is ~1/2 or less.
    """
    v = _sorted(values, False)
    z = _sorted(null, overwrite_null)
    n, m = v.size, z.size
    if n == 0 or m == 0:
        return None, 0.0
    # The candidates are the sorted values above the median, ties included (a tie repeats its
    # cut's figures, and the first maximum is kept): a view of the sorted copy, no unique copy.
    cuts = v[np.searchsorted(v, _sorted_median(v), side="right"):]
    if cuts.size == 0:
        return None, 0.0
    # The counts held as int32 (exact below 2**31; their float64 figures are the same), the float64
    # figures built a chunk at a time: 4 B a point over the N/2 candidates, not ~30.
    dtype = np.int32 if max(n, m) < 2 ** 31 - 1 else np.int64
    above = _survival(v, cuts, dtype)
    tail = _survival(z, cuts, dtype)
    chunks = [slice(i, i + CHUNK) for i in range(0, cuts.size, CHUNK)]

    def figures(s):
        return above[s].astype(np.float64), (tail[s] + 1.0) / (m + 1.0)

    edges = 0.0
    for _ in range(E_ITERATIONS):
        new = float(np.clip(max(float(np.max(a - (n - edges) * f)) for a, f in map(figures, chunks)), 0.0, n))
        if abs(new - edges) < E_TOLERANCE:
            edges = new
            break
        edges = new
    best, best_f1 = None, -np.inf
    for s in chunks:
        a, f = figures(s)
        tp = a - (n - edges) * f
        denominator = a + edges
        f1 = np.where(denominator > 0, 2.0 * tp / np.maximum(denominator, 1e-300), -np.inf)
        j = int(np.argmax(f1))
        if f1[j] > best_f1:  # strictly: the first maximum, as argmax over the whole
            best, best_f1 = s.start + j, float(f1[j])
    return (None if best is None else float(cuts[best])), edges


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
