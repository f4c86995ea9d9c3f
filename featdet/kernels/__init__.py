"""Compiled (Numba) kernels, one module per concern, beside the NumPy module each speeds up.

=================  =============================================  ====================
module             kernels                                        imported by
=================  =============================================  ====================
``grid``           uniform grids, block gathering, Morton keys,   the kernels below
                   the kNN grid kept from the spatial order
``eigen``          3x3 symmetric eigenproblems                    normals, saliency,
                                                                  boundary kernels
``sort``           in-place sorts of short runs, the radix        neighbors, splitting,
                   argsort of cell keys, parallel row gathers     grid kernels,
                                                                  featdet.neighbors
``neighbors``      radius balls, kNN (of all or some points),     featdet.neighbors
                   mean spacing
``order``          spatial order of the points                    featdet.neighbors
``normals``        PCA of kNN rows, MST orientation               featdet.normals,
                                                                  .denoise, .adaptive
``saliency``       centroid projections, weight terms, wide balls featdet.saliency
``splitting``      neighbourhood splitting                        featdet.splitting
``boundary``       boundary scores and voting tensors             featdet.boundary
``creases``        two-plane fits, quadric residuals              featdet.levers.creases
``faces``          region growing of near-coplanar points         featdet.levers.faces
``facelines``      two faces' lines: the edge test, the smooth    featdet.levers.facelines,
                   test (``crease_faces``)                        .face_creases
``warmup``         :func:`~featdet.kernels.warmup.warm_up`        service workers, tests
=================  =============================================  ====================

No kernel module imports featdet outside this package, and this ``__init__`` imports
nothing (importing a NumPy module never imports Numba).

Each public function keeps its NumPy implementation as the reference; when
:data:`featdet._backend.BACKEND` is ``"numba"`` it calls its kernel module instead.
The kernels compute the same quantities by the same formulas, one neighbourhood at
a time in compiled loops, in parallel over the cores (``prange``), with scratch
memory per chunk instead of per-entry temporaries (tests/test_kernels.py checks
both paths against each other and against brute force).

- Neighbour search: a uniform grid (:class:`featdet.kernels.grid.Grid`), points sorted by cell, the
  coordinates copied per coordinate (SoA). Kernels loop over cells: the candidates
  of a cell's block (3x3x3 cells; 5x5x5 half-size cells for the boundary ball) are
  gathered once into contiguous scratch, and every query of the cell runs one
  branch-free, vectorised loop over them. Column ranges come from cursors that
  only move forward (cells are visited in key order), not from binary searches.
  k-nearest queries grow the block ring by ring until the k-th distance is covered,
  up to MAX_RING rings. Results come out in the caller's point order. A kNN query of
  some points only (``knn_rows``: the creases' and thin walls' 33 neighbours) runs the
  same search over the cells holding them, no KD-tree. Cells are sorted by a stable
  LSD radix sort (NumPy's permutation); the detector's kNN queries reuse the grid its
  spatial order built (``keep_ordered_grid``: the same cells and coordinates, checked).
- Clouds a uniform grid does not fit take SciPy's KD-tree instead, with the same
  results: the few queries that MAX_RING rings do not settle (far outliers), kNN
  clouds whose fullest cell would hold most of the cloud (GRID_MAX_POPULATION), and
  grids that do not fit (:attr:`Grid.fits`: more than GRID_MAX_SPAN cells along an
  axis, where floating-point cell indices lose precision, or cells coarsened to keep
  int64 keys); radius and boundary wrappers then return None and the caller runs
  the reference path.
- 3x3 symmetric eigenproblems: closed form (trigonometric) with a cross-product
  eigenvector and a Rayleigh-quotient eigenvalue; Jacobi when eigenvalues nearly
  coincide.
- Normal orientation: Borůvka's MST directly on the kNN rows, in parallel over row
  blocks; the signs from the parities its union-find keeps (no tree, no BFS).
- Creases: the two-plane fit (two-means on the normals, planes by Jacobi) and the
  quadric residual of each row in compiled loops; a row whose plane is undetermined
  beyond round-off (a face of 1-2 points) is recomputed by the NumPy reference, whose
  LAPACK would pick another plane (so both backends label alike).
- Splitting: brute force over the halves for short rows (vectorised), the azimuth
  sweep of featdet.splitting for long ones.

Compilation is cached on disk (``cache=True``), and a process loads the cache through
:class:`~featdet.kernels._jit.KernelCache` (every kernel module takes ``njit`` from ``_jit``):
without Numba's refresh of its whole target context, which a cached kernel does not need.
:func:`~featdet.kernels.warmup.warm_up` loads (or compiles)
every kernel with the argument types the wrappers pass, so a service worker pays it
once at start and never in a job. Every wrapper casts its arguments to those types
(float64 coordinates, int64 offsets, int32 CSR ids; kNN rows int32, or int64 as given where
the kernel reads either), so no call triggers a new compilation (tests/test_warmup.py
checks a detection of each path in a fresh process).
"""
