"""Surface reconstruction benchmark: ``python bench/reconstruct.py``.

Runs ``featdet.applications.reconstruct`` (iPSR on the detected features) from the
features only and from features + sample (the default), beside the baseline a user
would try first (one screened Poisson on all points with the detector's PCA normals,
same depth and point weight), on

- Fandisk: 100 000 points sampled from ``shared/data/meshes/fandisk.obj``, clean and with
  Gaussian noise of 0.3 % of the bounding-box diagonal; the mesh is the true surface;
- cadset parts (``shared/data/cadset``), clean and noisy: cadset ships no meshes, so the
  clean cloud (30 000 points) stands in for the true surface (see "Measures").

Measures (lengths as a share of the true surface's bounding-box diagonal):

- **Chamfer**: the symmetric mean distance, (mean d(mesh -> truth) + mean d(truth ->
  mesh)) / 2, over 200 000 area-uniform samples of each mesh. Distances to a mesh are
  exact point-to-triangle distances (PyMeshLab's Hausdorff filter). With the cadset
  proxy, d(mesh -> truth) is to the nearest clean point, which adds up to about half a
  spacing (0.1-0.2 % of the diagonal) even for a perfect mesh.
- **Normal consistency**: mean |n_mesh . n_true| between each sample and the nearest
  sample of the other surface, both ways (1 = every normal agrees; Fandisk only).
- **Watertight**: every edge of the mesh shared by exactly two faces.
- **Sharp edges**: the distance from the true sharp edges to the mesh, mean and 90th
  percentile: Fandisk's mesh edges whose faces meet at more than 30 degrees, sampled
  every 0.05 % of the diagonal; cadset's points labelled as edges (clean positions). A
  mesh that rounds an edge off by a fillet of radius rho lies rho (sqrt 2 - 1) from a
  right-angled edge, so this is how much of the edges the mesh keeps.
- **Time**: detection and reconstruction (seconds of wall time on a shared machine).

Writes ``bench/out/reconstruct.json`` and the ``## Surface reconstruction`` section of
docs/benchmarks.md. Options: ``--quick`` (Fandisk clean only), ``--no-docs``, ``--from-json``
(rewrite the section from the last run's JSON). A full run takes about 25 minutes of
wall time on this shared 2-core machine.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import featdet  # noqa: E402
from featdet.applications.reconstruct import reconstruct  # noqa: E402
from featdet.io import read_cloud  # noqa: E402
from featdet.mesh import _sample_segments, fandisk, read_obj, shared_data_root, shared_mesh_path  # noqa: E402
from featdet.mesh import sharp_edges  # noqa: E402
from featdet.synthetic import sample_triangles, triangle_normals  # noqa: E402
from report import commit_label, replace_section  # noqa: E402  (bench/report.py)

VARIANTS = {
    "iPSR from features": {"source": "features"},
    "iPSR from features + sample (default)": {},
    "baseline: screened Poisson, all points, PCA normals": {"source": "all", "iterations": 0},
}
FANDISK_POINTS = 100_000
FANDISK_NOISE = [0.0, 0.003]
CADSET_PARTS = ["tm_featuretype", "tm_angle_block"]
SAMPLES = 200_000
#: Fandisk's spacing sqrt(area / 100 000) as a share of its diagonal (0.0246 / 7.616).
FANDISK_SPACING_SHARE = 0.02463 / 7.6156


def point_to_mesh(points: np.ndarray, vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Exact distance of each point to the triangle mesh, shape (N,) (PyMeshLab)."""
    import pymeshlab

    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(np.ascontiguousarray(points, dtype=np.float64)))
    ms.add_mesh(pymeshlab.Mesh(vertices, faces))
    ms.get_hausdorff_distance(sampledmesh=0, targetmesh=1, savesample=True, samplevert=True, sampleedge=False,
                              samplefauxedge=False, sampleface=False, samplenum=len(points),
                              maxdist=pymeshlab.PureValue(1e30))
    # The filter adds the closest points, then the samples whose scalar is the distance.
    samples = ms.mesh(ms.mesh_number() - 1)
    assert samples.vertex_number() == len(points)
    return np.asarray(samples.vertex_scalar_array(), dtype=np.float64)


def surface_sample(vertices, faces, n, seed=0):
    tri = vertices[faces]
    normals, areas = triangle_normals(tri)
    keep = areas > 0
    return sample_triangles(tri[keep], n, np.random.default_rng(seed), normals[keep], areas[keep])


def mesh_measures(rec, truth: dict) -> dict:
    """Chamfer, normal consistency and sharp-edge distance of a reconstruction vs the truth."""
    diag = truth["diag"]
    rp, rn = surface_sample(rec.vertices, rec.faces, SAMPLES, seed=1)
    to_rec = point_to_mesh(truth["points"], rec.vertices, rec.faces)
    if truth.get("faces") is not None:
        from_rec = point_to_mesh(rp, truth["vertices"], truth["faces"])
    else:  # cadset: the clean cloud is the surface
        from_rec = cKDTree(truth["points"]).query(rp, k=1)[0]
    out = {
        "chamfer": float((from_rec.mean() + to_rec.mean()) / 2 / diag),
        "mesh_to_truth": float(from_rec.mean() / diag),
        "truth_to_mesh": float(to_rec.mean() / diag),
    }
    if truth.get("normals") is not None:
        _, i = cKDTree(truth["points"]).query(rp, k=1)
        a = np.abs(np.einsum("ij,ij->i", rn, truth["normals"][i])).mean()
        _, j = cKDTree(rp).query(truth["points"], k=1)
        b = np.abs(np.einsum("ij,ij->i", truth["normals"], rn[j])).mean()
        out["normal_consistency"] = float((a + b) / 2)
    else:
        out["normal_consistency"] = None
    edge = point_to_mesh(truth["edges"], rec.vertices, rec.faces)
    out["edge_mean"] = float(edge.mean() / diag)
    out["edge_p90"] = float(np.percentile(edge, 90) / diag)
    return out


def fandisk_truth() -> dict:
    v, f = read_obj(shared_mesh_path("fandisk.obj"))
    diag = float(np.linalg.norm(v.max(axis=0) - v.min(axis=0)))
    pts, nrm = surface_sample(v, f, SAMPLES, seed=2)
    e = sharp_edges(v, f)
    edges, _ = _sample_segments(v[e[:, 0]], v[e[:, 1]], 0.0005 * diag)
    return {"vertices": v, "faces": f, "diag": diag, "points": pts, "normals": nrm, "edges": edges}


def clouds(quick: bool):
    """(name, kind, points, truth) for every cloud of the benchmark."""
    truth = fandisk_truth()
    for noise in FANDISK_NOISE[:1] if quick else FANDISK_NOISE:
        c = fandisk(FANDISK_POINTS, seed=0, noise=noise)
        yield f"Fandisk, noise {100 * noise:g} %", c.points, truth
    if quick:
        return
    root = shared_data_root() / "cadset"
    for part in CADSET_PARTS:
        clean = read_cloud(root / "clean" / f"{part}.ply")
        pts = clean.points
        label = np.asarray(clean.properties["label"]) != 0
        t = {"diag": float(np.linalg.norm(pts.max(axis=0) - pts.min(axis=0))), "points": pts,
             "normals": None, "edges": pts[label], "faces": None}
        for kind in ("clean", "noisy"):
            cloud = clean if kind == "clean" else read_cloud(root / "noisy" / f"{part}.ply")
            yield f"cadset {part}, {kind}", cloud.points, t


def run(quick: bool) -> dict:
    rows = []
    for name, points, truth in clouds(quick):
        t0 = time.perf_counter()
        d = featdet.detect(points)
        t_detect = time.perf_counter() - t0
        for variant, params in VARIANTS.items():
            t0 = time.perf_counter()
            try:
                rec = reconstruct(points, d.labels != 0, d.normals, d.params.spacing, params)
            except featdet.errors.FeatdetError as exc:
                rows.append({"cloud": name, "variant": variant, "error": str(exc)})
                print(f"{name:34s} {variant:52s} error: {exc}", flush=True)
                continue
            t_rec = time.perf_counter() - t0
            m = mesh_measures(rec, truth)
            row = {"cloud": name, "variant": variant, "points": len(points), "features": int((d.labels != 0).sum()),
                   **rec.summary(), **m, "time_detect": t_detect, "time_reconstruct": t_rec}
            rows.append(row)
            print(f"{name:34s} {variant:52s} chamfer {100 * m['chamfer']:.3f} %  edges {100 * m['edge_mean']:.3f} % "
                  f"watertight {rec.watertight}  rounds {rec.iterations} ({rec.stop})  {t_rec:.0f} s", flush=True)
    return {
        "date": _dt.date.today().isoformat(), "commit": commit_label(ROOT),
        "machine": f"{platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}",
        "rows": rows,
    }


def _pct(x):
    return "—" if x is None else f"{100 * x:.3f} %"


def markdown(result: dict) -> str:
    lines = ["## Surface reconstruction", ""]
    lines.append(f"Generated by `python bench/reconstruct.py` on {result['date']} at commit `{result['commit']}` "
                 f"({result['machine']}; shared with other jobs, so times are wall times under load). "
                 "Machine-readable: `bench/out/reconstruct.json`. How each measure is taken: the script's "
                 "docstring. Lengths are shares of the bounding-box diagonal; cadset's truth is its clean cloud "
                 "(no meshes ship with it), which adds 0.1-0.2 % to its Chamfer distances.")
    lines.append("")
    lines.append("| cloud | variant | points used | Chamfer | normal consistency | watertight | sharp edges: mean | "
                 "p90 | rounds (stop) | time: detect + reconstruct |")
    lines.append("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for r in result["rows"]:
        if "error" in r:
            lines.append(f"| {r['cloud']} | {r['variant']} | error: {r['error']} |  |  |  |  |  |  |  |")
            continue
        nc = "—" if r["normal_consistency"] is None else f"{r['normal_consistency']:.4f}"
        lines.append(f"| {r['cloud']} | {r['variant']} | {r['points_used']:,} of {r['points']:,} | "
                     f"{_pct(r['chamfer'])} | {nc} | {'yes' if r['watertight'] else '**no**'} | "
                     f"{_pct(r['edge_mean'])} | {_pct(r['edge_p90'])} | {r['iterations']} ({r['stop']}) | "
                     f"{r['time_detect']:.1f} + {r['time_reconstruct']:.1f} s |")
    lines.append("")
    lines += _findings(result)
    return "\n".join(lines)


def _findings(result: dict) -> list[str]:
    rows = {(r["cloud"], r["variant"]): r for r in result["rows"] if "error" not in r}
    default = rows.get(("Fandisk, noise 0 %", "iPSR from features + sample (default)"))
    out = []
    if default is not None:
        spacing = FANDISK_SPACING_SHARE
        ok = default["chamfer"] < 0.005 and default["watertight"]
        kept = default["edge_mean"] < 0.5 * spacing
        out.append(
            f"**The goal** (`featdet reconstruct` with its defaults on a 100 000-point Fandisk sample: watertight, "
            f"within 0.5 % of the diagonal, sharp edges kept): Chamfer {_pct(default['chamfer'])}, watertight "
            f"{'yes' if default['watertight'] else 'no'} ({'met' if ok else 'NOT met'}). Sharp edges "
            f"{'kept' if kept else 'NOT kept'}: the mean distance from the true sharp edges (faces meeting at "
            f"more than 30 degrees) to the mesh is {_pct(default['edge_mean'])} of the diagonal, "
            f"{default['edge_mean'] / spacing:.2f} point spacings (the spacing is {_pct(spacing)} of the "
            f"diagonal); an edge counts as kept when the mesh passes within half a spacing of it on average, "
            f"closer than the points themselves resolve it (a right-angled edge rounded by a fillet of radius "
            f"rho lies 0.41 rho from the mesh, so half a spacing is a fillet of 1.2 spacings).")
        out.append("")
    feats = [r for (c, v), r in rows.items() if v == "iPSR from features"]
    fs = [r for (c, v), r in rows.items() if v == "iPSR from features + sample (default)"]
    base = {c: r for (c, v), r in rows.items() if v.startswith("baseline")}
    if feats and fs:
        open_ = sum(not r["watertight"] for r in feats)
        share = [r["points_used"] / r["points"] for r in fs]
        closer_edges = [r["cloud"] for r in fs if r["cloud"] in base and r["edge_mean"] < base[r["cloud"]]["edge_mean"]]
        closer = [r["cloud"] for r in fs if r["cloud"] in base and r["chamfer"] < base[r["cloud"]]["chamfer"]]
        out.append(
            f"Reading the table: from the features only, the flat faces have no points and Poisson bridges "
            f"them (Chamfer {100 * min(r['chamfer'] for r in feats):.1f}-{100 * max(r['chamfer'] for r in feats):.1f} %, "
            f"{open_} of {len(feats)} meshes open), as the paper's Fig. 29 (b, c) shows; adding one point per "
            f"cube of 3 spacings closes {sum(r['watertight'] for r in fs)} of {len(fs)}. It uses "
            f"{100 * min(share):.0f}-{100 * max(share):.0f} % of the points. Beside the baseline (every point, one "
            f"solve), its Chamfer distance is smaller on {len(closer)} of {len(fs)} clouds "
            f"({', '.join(closer) or 'none'}) and its mesh is closer to the true sharp edges on "
            f"{len(closer_edges)} ({', '.join(closer_edges) or 'none'}). On the cadset parts the rounds mostly end by "
            f"the stall rule (edge points keep flipping), which makes iPSR slower than the baseline there. Times "
            f"are wall times on a 2-core machine shared with other jobs (the same solve took from 2 to 7 s).")
        out.append("")
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="Fandisk clean only")
    ap.add_argument("--no-docs", action="store_true", help="do not rewrite docs/benchmarks.md")
    ap.add_argument("--from-json", action="store_true",
                    help="only rewrite the docs section from bench/out/reconstruct.json (no runs)")
    args = ap.parse_args(argv)
    out = ROOT / "bench" / "out" / "reconstruct.json"
    if args.from_json:
        result = json.loads(out.read_text())
    else:
        result = run(args.quick)
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(result, indent=2) + "\n")
        print(f"wrote {out}")
    if not args.no_docs:
        replace_section(ROOT / "docs" / "benchmarks.md", "## Surface reconstruction", markdown(result))
        print("updated docs/benchmarks.md")
    return 0


if __name__ == "__main__":
    sys.exit(main())
