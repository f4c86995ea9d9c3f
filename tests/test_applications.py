import numpy as np

from featdet import synthetic
from featdet.applications import extract_feature_lines, segment, write_polylines_obj
from featdet.neighbors import mean_spacing


def test_cube_segments_into_its_six_faces():
    c = synthetic.cube(12000, seed=0)
    labels = segment(c.points, c.feature, normals=c.normals, max_angle_deg=30)
    assert labels.min() == 0 and labels.max() == 5
    # Each region is one face: the coordinate at ±0.5 is the same for all its points.
    for r in range(6):
        pts = c.points[(labels == r) & ~c.feature]
        on_face = np.isclose(np.abs(pts), 0.5)
        assert on_face.all(axis=0).any()
    sizes = np.bincount(labels)
    assert sizes.min() > 0.8 * sizes.max()


def test_segment_without_free_points_and_bad_shapes():
    pts = np.random.default_rng(0).random((20, 3))
    assert (segment(pts, np.ones(20, bool)) == -1).all()
    try:
        segment(pts, np.ones(3, bool))
    except ValueError as exc:
        assert "shape" in str(exc)
    else:  # pragma: no cover
        raise AssertionError("expected ValueError")


def test_cube_feature_lines_follow_its_twelve_edges(tmp_path):
    c = synthetic.cube(20000, seed=1)
    spacing = mean_spacing(c.points)
    lines = extract_feature_lines(c.points, c.feature, spacing)
    total = lines.lengths().sum()
    assert 0.85 * 12 < total < 1.05 * 12  # twelve unit edges, the tree breaks each cycle once
    # Every node lies near an edge: two of its coordinates are at ±0.5.
    near = (np.abs(np.abs(lines.nodes) - 0.5) < 3 * spacing).sum(axis=1) >= 2
    assert near.mean() > 0.95
    out = tmp_path / "lines.obj"
    write_polylines_obj(out, lines)
    text = out.read_text()
    assert text.count("\nl ") == len(lines.polylines) and "\nv " in text
