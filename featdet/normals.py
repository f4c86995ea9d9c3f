"""Normals: PCA over k nearest neighbours, oriented by MST propagation (Hoppe 1992).

The orientation follows Hoppe et al.: a graph over the k nearest neighbours with
edge cost ``1 − |n_i·n_j|``, its minimum spanning tree, and each child flipped to
agree with its parent. Every connected component gets its own seed: the point with
the largest z, whose normal is made to point towards +z (Hoppe's rule).

The propagation is vectorised: a child's sign is the parity of "flip" edges on its
path to the root, which pointer jumping (``f ← f xor f[parent]``, ``parent ←
parent[parent]``) computes for all points in O(N log depth) array operations.

With the Numba backend (:mod:`featdet._backend`) the PCA runs per point with a 3x3
Jacobi eigensolver, and the orientation builds the same minimum spanning tree by
Borůvka's algorithm directly on the kNN rows (edges ordered by cost, then by their
end points, so ties are broken deterministically) and reads each point's sign off the
parities its union-find keeps while merging (the same signs as a BFS over the tree).
The raw normals then differ from the reference ones at most by their (arbitrary)
sign, the oriented ones not at all unless two edge costs tie exactly.
"""

from __future__ import annotations

import numpy as np

from . import _backend
from .neighbors import CHUNK_ENTRIES


def _kernels():
    """The compiled kernels behind this module (imports Numba: numba backend only)."""
    from .kernels import normals

    return normals


_EDGE_EPS = 1e-9  # csgraph treats 0-cost edges as absent; keep parallel normals connected


def covariance_normals(points: np.ndarray, neighbors: np.ndarray) -> np.ndarray:
    """Unit normals from the covariance of each point's neighbours.

    Parameters
    ----------
    points : ndarray, shape (N, 3)
    neighbors : ndarray of int, shape (N, k)
        Neighbour indices per point (the point itself may be included).

    Returns
    -------
    ndarray, shape (N, 3)
        Eigenvector of the smallest eigenvalue of each neighbourhood covariance;
        the sign is arbitrary (see :func:`orient_mst`).
    """
    if _backend.use_numba():
        return _kernels().pca_normals(points, neighbors)
    n, k = neighbors.shape
    out = np.empty((n, 3), dtype=np.float64)
    step = max(1, CHUNK_ENTRIES // max(k, 1))
    for s in range(0, n, step):
        nb = points[neighbors[s : s + step]]  # (c, k, 3)
        nb = nb - nb.mean(axis=1, keepdims=True)
        cov = np.einsum("cki,ckj->cij", nb, nb)
        _, vecs = np.linalg.eigh(cov)
        out[s : s + step] = vecs[:, :, 0]
    return out


def _riemannian_mst(normals: np.ndarray, neighbors: np.ndarray):
    """Symmetric MST (CSR, N x N) of the kNN graph with Hoppe's cost 1 − |n_i·n_j|."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import minimum_spanning_tree

    n, k = neighbors.shape
    rows = np.repeat(np.arange(n), k)
    cols = neighbors.ravel()
    keep = rows != cols
    rows, cols = rows[keep], cols[keep]
    cost = 1.0 - np.abs(np.einsum("ij,ij->i", normals[rows], normals[cols])) + _EDGE_EPS
    graph = coo_matrix((cost, (rows, cols)), shape=(n, n)).tocsr()
    graph = graph.maximum(graph.T)  # symmetric: an edge if either is a neighbour of the other
    tree = minimum_spanning_tree(graph)
    return tree.maximum(tree.T).tocsr()


def orient_mst(points: np.ndarray, normals: np.ndarray, neighbors: np.ndarray, overwrite: bool = False,
               out: np.ndarray | None = None) -> np.ndarray:
    """Orient ``normals`` consistently by minimum-spanning-tree propagation.

    Parameters
    ----------
    points : ndarray, shape (N, 3)
    normals : ndarray, shape (N, 3)
        Unit normals of arbitrary sign.
    neighbors : ndarray of int, shape (N, k)
        k-nearest-neighbour graph (self entries are ignored).
    overwrite : bool
        The numba backend may reorder the entries within each row of ``neighbors``
        (int32, C-contiguous) instead of working on a copy (memory: 4 bytes per entry);
        for a caller with no further use for them.
    out : ndarray, shape (N, 3), optional
        Where to write the result (may be ``normals`` itself: flipped in place, no
        fresh (N, 3) array; memory).

    Returns
    -------
    ndarray, shape (N, 3)
        ``normals`` with signs flipped so that tree neighbours agree and each
        component's highest point has a normal with non-negative z.
    """
    if _backend.use_numba():
        sign = _kernels().mst_orient_signs(points, normals, neighbors, overwrite)
        return np.multiply(normals, sign[:, None], out=out)
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import breadth_first_order, connected_components

    n = neighbors.shape[0]
    tree = _riemannian_mst(normals, neighbors)

    # One seed per component: its highest point; a virtual root joins all seeds.
    ncomp, comp = connected_components(tree, directed=False)
    order = np.lexsort((-points[:, 2], comp))
    first = np.ones(n, dtype=bool)
    first[1:] = comp[order[1:]] != comp[order[:-1]]
    seeds = order[first]

    tree = tree.tocoo()
    virtual = n
    rr = np.concatenate([tree.row, np.full(ncomp, virtual), seeds])
    cc = np.concatenate([tree.col, seeds, np.full(ncomp, virtual)])
    full = coo_matrix((np.ones(rr.size), (rr, cc)), shape=(n + 1, n + 1)).tocsr()
    _, pred = breadth_first_order(full, virtual, directed=False, return_predecessors=True)

    parent = pred[:n].astype(np.int64)
    # flip[i]: whether i must point opposite to its parent's (final) direction.
    flip = np.zeros(n + 1, dtype=bool)
    is_seed = parent == virtual
    child = ~is_seed
    flip[:n][child] = np.einsum("ij,ij->i", normals[child], normals[parent[child]]) < 0
    flip[:n][is_seed] = normals[is_seed, 2] < 0
    parent_full = np.append(parent, virtual)
    # Pointer jumping: after the loop flip[i] is the xor of flips up to the root.
    while True:
        done = parent_full == virtual
        if done.all():
            break
        flip = flip ^ np.where(done, False, flip[parent_full])
        parent_full = np.where(done, parent_full, parent_full[parent_full])
    sign = np.where(flip[:n], -1.0, 1.0)
    return np.multiply(normals, sign[:, None], out=out)


def orient_mst_reference(points: np.ndarray, normals: np.ndarray, neighbors: np.ndarray) -> np.ndarray:
    """Slow, obviously-correct orientation (BFS over the tree with a Python loop).

    Same tree, seeds and rule as :func:`orient_mst`; for tests only.
    """
    n = neighbors.shape[0]
    tree = _riemannian_mst(normals, neighbors)
    out = normals.copy()
    seen = np.zeros(n, dtype=bool)
    for s in np.argsort(-points[:, 2], kind="stable"):
        if seen[s]:
            continue
        if out[s, 2] < 0:
            out[s] = -out[s]
        seen[s] = True
        queue = [s]
        while queue:
            u = queue.pop()
            for v in tree.indices[tree.indptr[u] : tree.indptr[u + 1]]:
                if not seen[v]:
                    seen[v] = True
                    if out[v] @ out[u] < 0:
                        out[v] = -out[v]
                    queue.append(v)
    return out


def estimate_normals(points: np.ndarray, neighbors: np.ndarray, orient: bool = True) -> np.ndarray:
    """PCA normals over ``neighbors`` (N, k), oriented by MST unless ``orient`` is False."""
    normals = covariance_normals(points, neighbors)
    return orient_mst(points, normals, neighbors) if orient else normals


def check_normals(normals: np.ndarray, n_points: int) -> np.ndarray:
    """Validate input normals (N, 3): finite and non-zero; returns them unit-length."""
    normals = np.asarray(normals, dtype=np.float64)
    if normals.shape != (n_points, 3):
        raise ValueError(f"normals must have shape ({n_points}, 3), got {normals.shape}")
    norm = np.linalg.norm(normals, axis=1)
    bad = ~np.isfinite(norm) | (norm < 1e-12)
    if bad.any():
        first = int(np.flatnonzero(bad)[0])
        raise ValueError(
            f"input normals must be finite and non-zero ({int(bad.sum())} are not, "
            f"first at point {first}); use normals='estimate'"
        )
    return normals / norm[:, None]
