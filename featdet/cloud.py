"""The in-memory point cloud that readers return and writers consume."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class PointCloud:
    """A point cloud as read from a file.

    Attributes
    ----------
    points : ndarray, shape (N, 3), float64
        Coordinates, finite.
    normals : ndarray, shape (N, 3), float64, or None
        Normals stored in the file (``nx ny nz``), if any.
    properties : dict of str to ndarray, shape (N,)
        Every per-point property of the input, in input order (``x``, ``y``, ``z``
        included), kept so that writers can write them back unchanged.
    source_format : str
        ``"ply"``, ``"xyz"``, ``"npy"``, ... (informational).
    """

    points: np.ndarray
    normals: np.ndarray | None = None
    properties: dict[str, np.ndarray] = field(default_factory=dict)
    source_format: str = "array"

    def __len__(self) -> int:
        return int(self.points.shape[0])

    @classmethod
    def from_arrays(cls, points, normals=None, *, source_format: str = "array", **properties) -> "PointCloud":
        """A cloud of ``points`` (N, 3) and optional ``normals`` (N, 3), and further per-point
        ``properties`` (N,). Its ``x y z`` (and ``nx ny nz``) properties are views of the
        (N, 3) arrays, which are not copied when already C-contiguous float64: the
        coordinates are held once. Unchecked: readers check (:mod:`featdet.io.common`)."""
        pts = np.ascontiguousarray(points, dtype=np.float64)
        nrm = None if normals is None else np.ascontiguousarray(normals, dtype=np.float64)
        props = {"x": pts[:, 0], "y": pts[:, 1], "z": pts[:, 2]}
        if nrm is not None:
            props.update(nx=nrm[:, 0], ny=nrm[:, 1], nz=nrm[:, 2])
        props.update({k: np.asarray(v) for k, v in properties.items()})
        return cls(pts, nrm, props, source_format)
