"""The levers beyond the paper: choices read from the data, each a named option of
:class:`featdet.params.DetectParams` that ``preset='paper'`` turns off (docs/method.md).

- :mod:`.adaptive`: the noise level, the share α of feature points and the auto cut;
- :mod:`.denoise`: noise-clipped projection (``denoise``);
- :mod:`.sheets`: the two faces of a thin wall told apart (``walls``, ``wall_noise``);
- :mod:`.creases`: a crease's band measured from its two planes (``crease_band``,
  ``crease_neighbours``, ``crease_floor``, ``crease_corners``, ``smooth_residual``) and no lone feature
  (``feature_support``; with ``declined_support`` also on the clipped clouds' final labels:
  :func:`featdet.stages.declined_support_applies`);
- :mod:`.faces`: on filtered noisy clouds, the points moved onto whole faces (``denoise_faces``);
- :mod:`.facelines`: the lines where two fitted faces meet, and a point's distance to them
  (``face_edges``, ``crease_faces``, ``face_edges_support``);
- :mod:`.facerefit`: the faces' height fields refitted to the input positions (``face_edges_fit``);
- :mod:`.tangential`: the noise in the faces' planes, read from the sampling's short pairs
  (``face_edges='tangential'``);
- :mod:`.slabs`: on noisy clouds the filter declines, thin walls' two faces as whole-region slabs,
  planes over the points of no surface, the sheets' outline points kept (``declined_walls``); where
  they decline, :mod:`featdet.stages` (``declined_slabs``, ``ridge_and_face_lines``) and
  :mod:`featdet.tiling.run` label their surfaces' face-pair lines on the clipped cloud (``declined_lines``);
- :mod:`.nullcut`: there too, the cut raised against the saliency of the surfaces' own face points
  (``declined_cut``);
- :mod:`.face_creases`: on noise-free clouds, a crease's band from the line of two whole faces
  (``crease_faces``, ``crease_faces_narrow``, ``crease_faces_smooth``);
- :mod:`.ridge`: on noisy clouds, the band thinned to its saliency ridge (``ridge_band``).

Each module keeps its NumPy reference beside the fast path; the stages of
:mod:`featdet.stages` call them.
"""
