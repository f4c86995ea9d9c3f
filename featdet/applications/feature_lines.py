"""Feature lines from feature points (paper Section 5).

1. **Refine**: move each feature point toward the centroid of the feature points
   within ``radius``, across the local line direction only, which pulls a detected
   band onto its ridge without clumping it.
2. **Thin**: downsample on a voxel grid of side ``step`` (one averaged point per voxel).
3. **Connect**: minimum spanning tree over the thinned points, linking only points
   closer than ``link``.
4. **Split** the tree into polylines at branch points (degree ≠ 2) and **prune** spurs:
   branches that end in a leaf and are shorter than ``min_length`` are dropped.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..neighbors import build_tree, radius_neighbors
from ..saliency import segment_sum


@dataclass
class FeatureLines:
    """Polylines through a cloud's features.

    Attributes
    ----------
    nodes : ndarray, shape (V, 3)
        Thinned feature points.
    polylines : list of ndarray of int64
        Each a sequence of node indices.
    """

    nodes: np.ndarray
    polylines: list[np.ndarray]

    def lengths(self) -> np.ndarray:
        return np.array(
            [np.linalg.norm(np.diff(self.nodes[p], axis=0), axis=1).sum() for p in self.polylines]
        )


def refine(points: np.ndarray, radius: float, iterations: int = 1) -> np.ndarray:
    """Pull each point onto the local centre line of its neighbours within ``radius``.

    The point moves to the centroid of its neighbours *across* the local line only:
    ``p' = c + ((p − c)·e)e`` with ``e`` the principal direction of the neighbourhood.
    A plain mean shift would also contract the points along the line into clumps.
    """
    out = np.asarray(points, dtype=np.float64).copy()
    for _ in range(iterations):
        ip, ind = radius_neighbors(out, radius)
        cnt = np.diff(ip)[:, None]
        own = np.repeat(np.arange(out.shape[0]), np.diff(ip))
        d = out[ind] - out[own]
        mean = segment_sum(d, ip) / cnt
        c = d - mean[own]
        cov = segment_sum(np.einsum("ei,ej->eij", c, c), ip) / cnt[:, :, None]
        e = np.linalg.eigh(cov)[1][:, :, 2]
        centre = out + mean
        out = centre + np.einsum("ij,ij->i", out - centre, e)[:, None] * e
    return out


def thin(points: np.ndarray, step: float) -> np.ndarray:
    """One averaged point per occupied voxel of side ``step``, shape (V, 3)."""
    keys = np.floor((points - points.min(axis=0)) / step).astype(np.int64)
    _, inverse, counts = np.unique(keys, axis=0, return_inverse=True, return_counts=True)
    inverse = inverse.ravel()
    sums = np.stack([np.bincount(inverse, weights=points[:, k]) for k in range(3)], axis=1)
    return sums / counts[:, None]


def _tree_adjacency(nodes: np.ndarray, link: float):
    tree = build_tree(nodes)
    pairs = tree.query_pairs(link, output_type="ndarray")
    if pairs.size == 0:
        return [[] for _ in range(len(nodes))]
    w = np.linalg.norm(nodes[pairs[:, 0]] - nodes[pairs[:, 1]], axis=1) + 1e-12
    from scipy.sparse import coo_matrix  # SciPy on first use: start-up time of every featdet command
    from scipy.sparse.csgraph import minimum_spanning_tree

    g = coo_matrix((w, (pairs[:, 0], pairs[:, 1])), shape=(len(nodes),) * 2)
    mst = minimum_spanning_tree(g).tocoo()
    adj: list[list[int]] = [[] for _ in range(len(nodes))]
    for a, b in zip(mst.row.tolist(), mst.col.tolist()):
        adj[a].append(b)
        adj[b].append(a)
    return adj


def _split_at_branches(adj) -> list[list[int]]:
    """Maximal paths whose inner nodes have degree 2 (cycles cannot occur in a tree)."""
    degree = [len(a) for a in adj]
    seen_edges: set[tuple[int, int]] = set()
    lines = []
    for start in range(len(adj)):
        if degree[start] == 2:
            continue
        for nxt in adj[start]:
            if (start, nxt) in seen_edges:
                continue
            path = [start, nxt]
            seen_edges.update({(start, nxt), (nxt, start)})
            prev, cur = start, nxt
            while degree[cur] == 2:
                step = adj[cur][0] if adj[cur][0] != prev else adj[cur][1]
                seen_edges.update({(cur, step), (step, cur)})
                prev, cur = cur, step
                path.append(cur)
            lines.append(path)
    return lines


def extract_feature_lines(
    points: np.ndarray,
    feature: np.ndarray,
    spacing: float,
    *,
    radius: float | None = None,
    step: float | None = None,
    link: float | None = None,
    min_length: float | None = None,
) -> FeatureLines:
    """Polylines through the feature points of a cloud.

    Parameters
    ----------
    points : ndarray, shape (N, 3)
    feature : ndarray of bool, shape (N,)
    spacing : float
        Mean point spacing r̄ (``detection.params.spacing``); the defaults scale with it.
    radius : float, optional
        Refinement radius (default 3 r̄).
    step : float, optional
        Voxel side of the thinning (default 2 r̄).
    link : float, optional
        Longest tree edge (default 2.5 × step).
    min_length : float, optional
        Spurs shorter than this are pruned (default 5 × step).
    """
    radius = 3 * spacing if radius is None else radius
    step = 2 * spacing if step is None else step
    link = 2.5 * step if link is None else link
    min_length = 5 * step if min_length is None else min_length
    feat = np.asarray(points, dtype=np.float64)[np.asarray(feature, dtype=bool)]
    if feat.shape[0] < 2:
        return FeatureLines(np.zeros((0, 3)), [])
    nodes = thin(refine(feat, radius), step)
    adj = _tree_adjacency(nodes, link)
    lines = _split_at_branches(adj)
    degree = np.array([len(a) for a in adj])

    def length(path):
        return float(np.linalg.norm(np.diff(nodes[path], axis=0), axis=1).sum())

    # A spur ends in a leaf; short ones are noise or the fringe of a thick band.
    kept = [
        np.asarray(p, dtype=np.int64)
        for p in lines
        if not ((degree[p[0]] == 1 or degree[p[-1]] == 1) and length(p) < min_length)
    ]
    return FeatureLines(nodes, kept)


def write_polylines_obj(path, lines: FeatureLines) -> None:
    """Write the polylines as an OBJ file of vertices and ``l`` line elements."""
    path = Path(path)
    used = sorted({int(i) for p in lines.polylines for i in p})
    index = {v: k + 1 for k, v in enumerate(used)}
    out = [f"# featdet feature lines: {len(lines.polylines)} polylines"]
    out += [f"v {x:.9g} {y:.9g} {z:.9g}" for x, y, z in lines.nodes[used]]
    out += ["l " + " ".join(str(index[int(i)]) for i in p) for p in lines.polylines]
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text("\n".join(out) + "\n")
    tmp.replace(path)
