"""Neighbourhood splitting and selection (Section 3.1, Fig. 3).

For a point p_i with current neighbourhood Ω (a masked CSR row, p_i included) and
centroid c_i, every neighbour p_j ≠ p_i defines the plane through p_i, p_j and c_i;
it cuts Ω into two closed halves (points on the plane, p_i among them, go to both).
Of the up to 2K halves, the one with the largest |(c_half − p_i)·n_i| becomes
Ωᶻ⁺¹(p_i) (k_i is fixed per point, so this is the half of largest δ).

Every such plane contains the axis a through p_i and c_i (n_i when c_i = p_i).
With φ_q the azimuth of p_q around a, the plane of p_j has normal a × (p_j − p_i)
and (a × u_j)·u_q = |u_j||u_q| sin(φ_q − φ_j), so its halves are the half-turn
windows [φ_j, φ_j + π] and [φ_j − π, φ_j]; points on the axis belong to every half.

Two implementations, equal up to ties (points within ~1e-12 rad of a plane):

- :func:`split_reference`: the definition, O(K²) per point, a Python loop (tests).
- :func:`split_sweep`: azimuths sorted once per point, each half a window over the
  doubled circular array, its sums read from prefix sums: O(K log K), vectorised
  over all points of a chunk.

Both keep the mask of a row unchanged when no plane is defined (every neighbour
on the axis).

With the Numba backend (:mod:`featdet._backend`) :func:`split_sweep` runs the same
sweep one row at a time in compiled code (same quantised azimuths, same windows,
same first-maximum rule; prefix sums per row instead of per chunk, so halves of
equal value up to round-off may be chosen differently).
"""

from __future__ import annotations

import numpy as np

from . import _backend
from .neighbors import size_chunks


def _kernels():
    """The compiled kernels behind this module (imports Numba: numba backend only)."""
    from .kernels import splitting

    return splitting


_AXIS_TOL = 1e-9  # relative to the neighbourhood extent: "on the axis" / "c_i = p_i"
_QBITS = 40  # azimuth quantisation: 2π ↦ 2**40 steps (≈ 6e-12 rad)
_FULL = np.int64(1) << _QBITS
_HALF = np.int64(1) << (_QBITS - 1)
_ROW_SHIFT = _QBITS + 2  # key = local_row << 42 | extended azimuth (< 2**41)


def _row_axes(off: np.ndarray, normals: np.ndarray, scale: np.ndarray) -> np.ndarray:
    """Unit axis through p_i and c_i per row; n_i where c_i coincides with p_i."""
    length = np.linalg.norm(off, axis=1)
    use_off = length > _AXIS_TOL * scale
    axis = normals.copy()
    axis[use_off] = off[use_off] / length[use_off, None]
    return axis


def tangent_basis(axis: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Right-handed orthonormal e1, e2 perpendicular to each unit axis (e1 × e2 = axis).

    Parameters
    ----------
    axis : ndarray, shape (M, 3)
        Unit vectors.

    Returns
    -------
    e1, e2 : ndarray, shape (M, 3)
        e1 = axis × x̂ normalised (axis × ŷ where |axis_x| ≥ 0.9), e2 = axis × e1.
    """
    helper = np.zeros_like(axis)
    use_x = np.abs(axis[:, 0]) < 0.9
    helper[use_x, 0] = 1.0
    helper[~use_x, 1] = 1.0
    e1 = np.cross(axis, helper)
    e1 /= np.linalg.norm(e1, axis=1)[:, None]
    e2 = np.cross(axis, e1)
    return e1, e2


def _gather_rows(indptr: np.ndarray, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Entry ids of ``rows`` (in row order) and the local row number of each."""
    starts = indptr[rows]
    lens = indptr[rows + 1] - starts
    local = np.repeat(np.arange(rows.size), lens)
    first = np.cumsum(lens) - lens
    eid = np.arange(int(lens.sum())) - np.repeat(first, lens) + np.repeat(starts, lens)
    return eid, local


def split_sweep(points, normals, indptr, indices, mask, rows):
    """Split the current neighbourhoods of ``rows`` and keep the best halves (fast path).

    Parameters
    ----------
    points, normals : ndarray, shape (N, 3)
    indptr, indices : CSR Ω⁰ neighbourhoods (row i holds i itself)
    mask : ndarray of bool, shape (E,)
        Entries of the current neighbourhoods Ωᶻ.
    rows : ndarray of int, shape (R,)
        Points whose neighbourhood is split (the candidates V).

    Returns
    -------
    ndarray of bool, shape (E,)
        The new mask: Ωᶻ⁺¹ for ``rows``, unchanged elsewhere.
    """
    rows = np.asarray(rows, dtype=np.int64)
    new_mask = mask.copy()
    if rows.size == 0:
        return new_mask
    if _backend.use_numba():
        ip = np.ascontiguousarray(indptr, dtype=np.int64)
        kmax = int((ip[rows + 1] - ip[rows]).max())
        _kernels().split_rows(
            np.ascontiguousarray(points, dtype=np.float64),
            np.ascontiguousarray(normals, dtype=np.float64),
            ip,
            np.ascontiguousarray(indices, dtype=np.int32),
            np.ascontiguousarray(mask, dtype=bool),
            np.ascontiguousarray(rows),
            kmax,
            new_mask,
        )
        return new_mask
    sizes = indptr[rows + 1] - indptr[rows]
    for start, stop in size_chunks(sizes):
        _split_chunk(points, normals, indptr, indices, mask, rows[start:stop], new_mask)
    return new_mask


def _split_chunk(points, normals, indptr, indices, mask, rows, new_mask):
    eid, local = _gather_rows(indptr, rows)
    keep = mask[eid]
    eid, local = eid[keep], local[keep]
    nrows = rows.size
    centre = rows[local]
    d = points[indices[eid]] - points[centre]
    n_row = normals[rows]

    cnt = np.bincount(local, minlength=nrows).astype(np.float64)
    off = np.stack([np.bincount(local, weights=d[:, k], minlength=nrows) for k in range(3)], axis=1)
    off /= np.maximum(cnt, 1.0)[:, None]
    ext = np.linalg.norm(d, axis=1)
    scale = np.zeros(nrows)
    np.maximum.at(scale, local, ext)
    axis = _row_axes(off, n_row, scale)
    e1, e2 = tangent_basis(axis)

    a = axis[local]
    u = d - np.einsum("ij,ij->i", d, a)[:, None] * a
    on_axis = np.linalg.norm(u, axis=1) <= _AXIS_TOL * scale[local]
    height = np.einsum("ij,ij->i", d, n_row[local])  # (p_q − p_i)·n_i

    ax_sum = np.bincount(local[on_axis], weights=height[on_axis], minlength=nrows)
    ax_cnt = np.bincount(local[on_axis], minlength=nrows).astype(np.float64)

    off_idx = np.flatnonzero(~on_axis)  # row-grouped, in entry order
    if off_idx.size == 0:
        return
    lo_row = local[off_idx]
    uo = u[off_idx]
    phi = np.arctan2(np.einsum("ij,ij->i", uo, e2[lo_row]), np.einsum("ij,ij->i", uo, e1[lo_row]))
    q = np.floor((phi + np.pi) * (float(_FULL) / (2.0 * np.pi))).astype(np.int64)
    np.clip(q, 0, _FULL - 1, out=q)

    base = lo_row.astype(np.int64) << _ROW_SHIFT
    keys = np.concatenate([base | q, base | (q + _FULL)])
    perm = np.argsort(keys, kind="stable")
    keys_s = keys[perm]
    h_off = height[off_idx]
    prefix = np.concatenate([[0.0], np.cumsum(np.concatenate([h_off, h_off])[perm])])

    # Half "+": azimuths in [φ_j, φ_j + π]; half "−": [φ_j + π, φ_j + 2π] ≡ [φ_j − π, φ_j].
    lo_p = np.searchsorted(keys_s, base | q, side="left")
    hi_p = np.searchsorted(keys_s, base | (q + _HALF), side="right")
    lo_m = np.searchsorted(keys_s, base | (q + _HALF), side="left")
    hi_m = np.searchsorted(keys_s, base | (q + _FULL), side="right")
    lo = np.stack([lo_p, lo_m], axis=1).ravel()
    hi = np.stack([hi_p, hi_m], axis=1).ravel()
    cand_row = np.repeat(lo_row, 2)
    total = prefix[hi] - prefix[lo] + ax_sum[cand_row]
    count = (hi - lo) + ax_cnt[cand_row]
    value = np.abs(total) / count

    # First maximum per row (candidates are row-grouped: j in entry order, "+" before "−").
    starts = np.flatnonzero(np.r_[True, cand_row[1:] != cand_row[:-1]])
    best_val = np.maximum.reduceat(value, starts)
    is_best = value == np.repeat(best_val, np.diff(np.r_[starts, value.size]))
    best_rows, first = np.unique(cand_row[is_best], return_index=True)
    winner = np.flatnonzero(is_best)[first]

    # Mark the winning window of each row over the sorted doubled array.
    marks = np.zeros(keys_s.size + 1, dtype=np.int64)
    np.add.at(marks, lo[winner], 1)
    np.add.at(marks, hi[winner], -1)
    in_window = np.cumsum(marks[:-1]) > 0
    copy_entry = np.concatenate([off_idx, off_idx])[perm]
    chosen = np.zeros(eid.size, dtype=bool)
    chosen[copy_entry[in_window]] = True
    chosen |= on_axis

    split_rows = np.zeros(nrows, dtype=bool)
    split_rows[best_rows] = True
    touched = split_rows[local]
    new_mask[eid[touched]] = chosen[touched]


def split_reference(points, normals, indptr, indices, mask, rows):
    """The splitting as defined, by brute force: O(K²) per point, for tests.

    Same parameters and result as :func:`split_sweep`.
    """
    new_mask = mask.copy()
    for i in np.asarray(rows, dtype=np.int64):
        ent = np.arange(indptr[i], indptr[i + 1])
        ent = ent[mask[ent]]
        d = points[indices[ent]] - points[i]
        n = normals[i]
        off = d.mean(axis=0)
        scale = np.linalg.norm(d, axis=1).max()
        axis = _row_axes(off[None], n[None], np.array([scale]))[0]
        u = d - np.outer(d @ axis, axis)
        on_axis = np.linalg.norm(u, axis=1) <= _AXIS_TOL * scale
        height = d @ n
        best_val, best_half = -1.0, None
        for j in np.flatnonzero(~on_axis):
            plane_normal = np.cross(axis, d[j])
            side = d @ plane_normal
            side[j] = 0.0  # p_j spans the plane; rounding must not push it off
            for half in (side >= 0, side <= 0):
                members = half | on_axis
                value = abs(height[members].sum()) / members.sum()
                if value > best_val:
                    best_val, best_half = value, members
        if best_half is not None:
            new_mask[ent] = best_half
    return new_mask


#: The two implementations by name, as chosen by ``DetectParams.splitting``.
SPLITTERS = {"sweep": split_sweep, "naive": split_reference}
