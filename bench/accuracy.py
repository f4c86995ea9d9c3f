"""Accuracy benchmark: ``python bench/accuracy.py``.

Scores featdet's defaults, the ``paper`` preset, an ablation (the defaults with one
lever changed) and every competitor output present, on

- every labelled cloud in ``../shared/data/pcednet/<set>/GT`` (PCEDNet supplementary
  material, Himeur et al., ACM TOG 2022, CC-BY 3.0; label = non-white colour);
- the 67 labelled CAD clouds of ``../shared/data/cadset`` (ABC, trimesh and Prusa i3
  parts; ``clean/`` and ``noisy/`` are the sets ``cad_clean`` and ``cad_noisy``;
  label = vertex property ``label``);
- Fandisk sampled from its mesh (``featdet.mesh.fandisk``) with analytic ground truth
  (sharp edges > 30 degrees, band 1 spacing), noise 0 %, 0.3 %, 1 %, 1.5 %, 2.5 % of
  the bounding-box diagonal, and a non-uniformly sampled version.

**Folds.** Every cloud is in the ``tune`` or the ``validate`` fold, by shape family
(near-duplicates in one fold): cadset's own ``fold`` column (``manifest.csv``), and
``bench/folds.csv`` for PCEDNet's sets and Fandisk (an ABC model's clean and noisy
copies share a fold; the fractal cube and its five noisy copies are one family).
Defaults are chosen on ``tune`` only; every table reports both.

Per set and fold: mean Pre / Rec / IoU / F1, the worst cloud, the share of clouds
below F1 0.3, and the published detectors' means on the same clouds. The prediction
scored is ``detection.labels != 0`` (feature or boundary); a competitor's is its
non-white points. Writes ``bench/out/accuracy.json`` and replaces the ``## Accuracy``
section of ``docs/benchmarks.md`` (other sections untouched).

Options: ``--sets a,b`` (default: all), ``--quick`` (defaults and paper only),
``--no-ablation``, ``--full-ablation`` (also the earlier levers), ``--fandisk-points N`` (default 50000), ``--timing-points N``
(Fandisk size of the timing runs, default 200000; 0 skips them), ``--sweep`` (the
Fandisk grid of "defaults vs the best setting", 112 settings, ~6 min), ``--no-docs``.
Clouds run one after the other: a 30K-point cloud takes ~0.5 s, so a configuration
over all sets takes ~2 minutes on this machine's 2 (shared) cores, and a process pool
would mostly compete with the other jobs on them. A run with the ablation (5 configurations) takes
about 40 minutes on the shared machine (``--full-ablation``: twice that).
"""

from __future__ import annotations

import argparse
import csv
import datetime as _dt
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import featdet  # noqa: E402
from featdet.io import read_cloud  # noqa: E402
from featdet.mesh import fandisk, shared_data_root  # noqa: E402
from featdet.metrics import score, truth_from_cloud  # noqa: E402
from featdet.params import PRESETS  # noqa: E402
from report import commit_label, replace_section  # noqa: E402  (bench/report.py)

COMPETITORS = ["pced", "abc", "CA", "pcpnetabc", "ecnet"]
COMPETITOR_NAMES = {
    "pced": "PCEDNet (trained on default)",
    "abc": "PCEDNet (trained on ABC)",
    "CA": "covariance analysis",
    "pcpnetabc": "PCPNet (trained on ABC)",
    "ecnet": "EC-Net",
}
SET_ORDER = ["abc", "abc_noise_0.04", "shrec", "default", "cad_clean", "cad_noisy", "fandisk"]
FOLDS = ["tune", "validate"]
#: A cloud below this F1 counts as a failure (the goals: none in a clean set).
FAIL_F1 = 0.3
FANDISK_NOISE = [0.0, 0.003, 0.01, 0.015, 0.025]
FANDISK_NONUNIFORM = 0.7



def read_folds() -> dict[tuple[str, str], str]:
    """{(set, cloud): 'tune'|'validate'}: ``bench/folds.csv`` and cadset's manifest."""
    folds = {}
    with open(ROOT / "bench" / "folds.csv", newline="", encoding="utf-8") as fh:
        for row in csv.DictReader(fh):
            folds[(row["set"], row["cloud"])] = row["fold"]
    manifest = shared_data_root() / "cadset" / "manifest.csv"
    if manifest.is_file():
        with open(manifest, newline="", encoding="utf-8") as fh:
            for row in csv.DictReader(fh):
                for kind in ("clean", "noisy"):
                    folds[(f"cad_{kind}", row["name"])] = row["fold"]
    return folds


FOLD_OF = read_folds()


PAPER_CFG = {"preset": "paper"}
#: Ablation: the defaults with one lever put back to the paper's behaviour (or an option turned on).
PAPER = PRESETS["paper"]
ABLATION = {
    "default": {},
    "- crease band (crease_band 0: the cut alone)": {"crease_band": 0.0},
    "- 20-neighbour crease fit (crease_neighbours 32)": {"crease_neighbours": 32},
    "- crease floor (crease_floor 0: the window alone)": {"crease_floor": 0.0},
    "- corners (crease_corners off: the cut decides where two planes do not fit)": {"crease_corners": False},
    "- smooth patches (smooth_residual 0)": {"smooth_residual": 0.0},
    "- feature support (feature_support 0: lone features kept)": {"feature_support": 0},
    "- curved-wall noise (wall_noise spread)": {"wall_noise": "spread"},
    "- the three fifth-pass rules (the fourth pass's defaults)": {"crease_band": 0.0, "smooth_residual": 0.0,
                                                                  "wall_noise": "spread"},
    "- thin walls (walls off)": {"walls": "off"},
    "- cut separation (plain Otsu)": {"cut_separation": 0.0},
    "- normal filter (denoise_mode clip: the clipped projection)": {"denoise_mode": "clip"},
    "- face projection (denoise_faces off: the filtered points as they are)": {"denoise_faces": "off"},
    "- whole faces' lines (crease_faces off)": {"crease_faces": False},
    "- narrow faces (crease_faces_narrow off)": {"crease_faces_narrow": False},
    "- smooth rows (crease_faces_smooth off)": {"crease_faces_smooth": False},
    "- face-pair lines (face_edges off)": {"face_edges": "off"},
    "- lines of the input-refitted faces (face_edges_fit filtered)": {"face_edges_fit": "filtered"},
    "- whole-region slabs off (declined_walls off)": {"declined_walls": "off"},
    "- the faces' cut on clipped declined clouds (declined_cut otsu)": {"declined_cut": "otsu"},
    "- labels read against the walls (slab_labels off)": {"slab_labels": "off"},
    # Options off by default, turned on (docs/method.md, eleventh, twelfth, fifteenth passes: why they are off).
    "+ face-pair lines wherever the filter ran (face_edges union)": {"face_edges": "union"},
    "+ supported face pairs' lines only (face_edges_support dihedral)": {"face_edges_support": "dihedral"},
    "+ lone features off the clipped clouds' labels (declined_support)": {"declined_support": True},
    "paper": {"preset": "paper"},
}
#: Sets the ablation rows run on by default: all of them. The noise-free rules act on
#: noisy clouds too once the normal filter (denoise_mode='normal_filter') has made them
#: clean, and the filter acts on noisy clouds only.
ABLATION_SETS = list(SET_ORDER)
#: Further rows with ``--full-ablation``: the earlier levers, one at a time.
MORE_ABLATION = {
    "- auto alpha (fixed alpha=0.08, 3 rounds)": {"alpha_mode": "fixed", "rounds": 3},
    "- denoise": {"denoise": 0.0},
    "- density spacing (mean NN)": {"spacing_mode": "nearest"},
    "- radius_noise (0)": {"radius_noise": 0.0},
    "- wide noise (the 8/16 two-scale estimate)": {"noise_model": "two_scale"},
    "- second scale (scale_noise 0)": {"scale_noise": 0.0},
    "- noise margin (0)": {"noise_margin": 0.0},
    "+ radius 2": {"radius": 2.0},
    "+ filter height reach (filter_reach noise; docs/method.md, ninth pass)": {"filter_reach": "noise"},
}
METRICS = ["precision", "recall", "iou", "f1", "mcc"]


def load_clouds(fandisk_points: int, sets=None):
    """[(set, name, points, truth, {competitor: pred})] of the chosen sets (None = all)."""
    out = []
    want = (lambda name: True) if sets is None else (lambda name: name in sets)
    base = shared_data_root() / "pcednet"
    if base.is_dir():
        for set_dir in sorted(p for p in base.iterdir() if (p / "GT").is_dir() and want(p.name)):
            for gt_path in sorted((set_dir / "GT").glob("*.ply")):
                cloud = read_cloud(gt_path)
                truth = truth_from_cloud(cloud, "color")
                comps = {}
                for comp in COMPETITORS:
                    path = set_dir / comp / gt_path.name
                    if path.is_file():
                        other = read_cloud(path)
                        if other.points.shape != cloud.points.shape or not np.allclose(other.points, cloud.points):
                            raise SystemExit(f"{path}: points differ from the GT file")
                        comps[comp] = truth_from_cloud(other, "color")
                out.append((set_dir.name, gt_path.stem, cloud.points, truth, comps))
    else:
        print(f"warning: {base} not found; PCEDNet clouds skipped", file=sys.stderr)
    cad = shared_data_root() / "cadset"
    for kind in ("clean", "noisy"):
        if not want(f"cad_{kind}"):
            continue
        if not (cad / kind).is_dir():
            print(f"warning: {cad / kind} not found; cad_{kind} skipped", file=sys.stderr)
            continue
        for path in sorted((cad / kind).glob("*.ply")):
            cloud = read_cloud(path)
            out.append((f"cad_{kind}", path.stem, cloud.points, truth_from_cloud(cloud, "label"), {}))
    if want("fandisk"):
        try:
            for noise in FANDISK_NOISE:
                c = fandisk(fandisk_points, noise=noise, seed=1)
                out.append(("fandisk", f"noise_{noise:.3f}", c.points, c.feature, {}))
            c = fandisk(fandisk_points, noise=0.0, seed=1, nonuniform=FANDISK_NONUNIFORM)
            out.append(("fandisk", "nonuniform", c.points, c.feature, {}))
        except FileNotFoundError as exc:
            print(f"warning: {exc}; Fandisk skipped", file=sys.stderr)
    missing = [f"{s}/{n}" for s, n, *_ in out if (s, n) not in FOLD_OF]
    if missing:
        raise SystemExit(f"no fold for {', '.join(missing)}: add them to bench/folds.csv")
    return out


def run_config(clouds, overrides):
    rows = {}
    for set_name, name, points, truth, _ in clouds:
        t0 = time.perf_counter()
        det = featdet.detect(points, overrides)
        elapsed = time.perf_counter() - t0
        s = score(det.labels != 0, truth)
        s["seconds"] = elapsed
        s["alpha_used"] = det.params.alpha_used
        s["noise_spacings"] = det.params.noise_abs / det.params.spacing
        s["labelled"] = float(np.count_nonzero(det.labels)) / det.labels.size
        rows[f"{set_name}/{name}"] = s
    return rows


def fold_stats(rows, clouds, metric_rows=None):
    """{set: {fold: stats}} with fold in tune/validate/all; stats = mean of each metric,
    n, the worst cloud (name, F1) and the share of clouds below :data:`FAIL_F1`.

    ``metric_rows`` restricts the clouds to those present in it (a competitor's)."""
    out = {}
    for set_name in SET_ORDER:
        for fold in FOLDS + ["all"]:
            keys = [f"{s}/{n}" for s, n, *_ in clouds if s == set_name
                    and (fold == "all" or FOLD_OF[(s, n)] == fold)]
            keys = [k for k in keys if k in rows]
            if not keys:
                continue
            st = {m: float(np.mean([rows[k][m] for k in keys])) for m in METRICS}
            worst = min(keys, key=lambda k: rows[k]["f1"])
            st.update(n=len(keys), worst=worst.split("/", 1)[1], worst_f1=float(rows[worst]["f1"]),
                      below=float(np.mean([rows[k]["f1"] < FAIL_F1 for k in keys])))
            out.setdefault(set_name, {})[fold] = st
    return out


def competitor_rows(clouds):
    res = {}
    for comp in COMPETITORS:
        rows = {}
        for set_name, name, _, truth, comps in clouds:
            if comp in comps:
                rows[f"{set_name}/{name}"] = score(comps[comp], truth)
        if rows:
            res[comp] = rows
    return res


#: Fandisk clouds of the goal "default within 0.05 of the best setting found" and the
#: grid searched for that best (the defaults with these fields changed).
SWEEP_CLOUDS = ["noise_0.003", "noise_0.010"]
SWEEP_GRID = {"radius": [1.6, 2.0, 2.5, 3.0, 3.5, 4.0, 5.0], "auto_alpha_factor": [0.85, 1.0, 1.25, 1.5],
              "scale_noise": [0.0, 2.0, 4.0, 4.8]}


def fandisk_sweep(clouds):
    """{cloud: {"default": f1, "best": f1, "best_config": {...}}} over SWEEP_GRID."""
    import itertools
    chosen = [c for c in clouds if c[0] == "fandisk" and c[1] in SWEEP_CLOUDS]
    out = {f"fandisk/{c[1]}": {"default": None, "best": -1.0, "best_config": None} for c in chosen}
    keys = list(SWEEP_GRID)
    for values in itertools.product(*(SWEEP_GRID[k] for k in keys)):
        cfg = dict(zip(keys, values))
        for set_name, name, points, truth, _ in chosen:
            f1 = score(featdet.detect(points, cfg).labels != 0, truth)["f1"]
            row = out[f"{set_name}/{name}"]
            if f1 > row["best"]:
                row["best"], row["best_config"] = f1, cfg
    for set_name, name, points, truth, _ in chosen:
        out[f"{set_name}/{name}"]["default"] = score(featdet.detect(points).labels != 0, truth)["f1"]
    return out


def timing(points_n: int):
    if points_n <= 0:
        return {}
    c = fandisk(points_n, noise=0.0, seed=1)
    cfgs = {
        "default": {},
        f"paper at the default radius ({PRESETS['default']['radius']:g} density spacings)": {
            "preset": "paper", "radius": PRESETS["default"]["radius"],
            "spacing_mode": PRESETS["default"]["spacing_mode"]},
        "paper": {"preset": "paper"},
    }
    out = {}
    for label, cfg in cfgs.items():
        featdet.detect(c.points[:2000], cfg)  # warm-up (imports, JIT if any)
        t0 = time.perf_counter()
        det = featdet.detect(c.points, cfg)
        total = time.perf_counter() - t0
        out[label] = {"seconds": total, "stages": {k: round(v, 3) for k, v in det.timings.items()},
                      "f1": score(det.labels != 0, c.feature)["f1"], "points": points_n}
    return out


# ----------------------------------------------------------------------------- report


def _fmt(x):
    return f"{x:.3f}"


def _fold_cell(st) -> str:
    return (f"**{_fmt(st['f1'])}** (n {st['n']}; worst {st['worst']} {_fmt(st['worst_f1'])}; "
            f"< {FAIL_F1}: {st['below'] * 100:.0f} %)")


def markdown(result) -> str:
    lines = ["## Accuracy", ""]
    lines.append(f"Generated by `python bench/accuracy.py` on {result['date']} at commit "
                 f"`{result['commit']}` ({result['machine']}). Machine-readable: `bench/out/accuracy.json`.")
    lines.append("")
    lines.append("Data: the labelled clouds of PCEDNet's supplementary material (Himeur, Lejemble, "
                 "Pellegrini, Paulin, Barthe, Mellado, *PCEDNet*, ACM TOG 41(1), 2022; "
                 "STORM-IRIT/pcednet-supp, CC-BY 3.0), label = non-white colour, competitors' "
                 "outputs scored by the same code; the 67 CAD clouds of `cadset` (`cad_clean`, and "
                 "`cad_noisy` with Gaussian noise of 0.5 mean spacings; ABC models, Koch et al. CVPR "
                 "2019; trimesh's test models, MIT; Prusa i3 printed parts, © Prusa Research, GPL-2.0; "
                 "truth = within 0.8 spacings of an ABC sharp curve or a mesh edge sharper than 30°); "
                 f"and Fandisk sampled from its mesh ({result['fandisk_points']} points, truth = within "
                 "1 spacing of an edge sharper than 30 degrees; noise in % of the bounding-box diagonal; "
                 f"`nonuniform` = density varying {FANDISK_NONUNIFORM} along x). Prediction = feature "
                 "or boundary.")
    lines.append("")
    lines.append("**Folds.** Every cloud is in the `tune` or the `validate` fold by shape family "
                 "(cadset: its manifest's `fold`; PCEDNet and Fandisk: `bench/folds.csv`, where an ABC "
                 "model's clean and noisy copies share a fold and the fractal cube's six copies are one "
                 "family). Defaults were chosen on `tune` only. Goals: mean F1 ABC ≥ 0.85, ABC noisy "
                 "≥ 0.50, SHREC ≥ 0.65, cad_clean ≥ 0.80, cad_noisy ≥ 0.55, no clean cloud below 0.30.")
    lines.append("")
    lines.append("### Mean F1 per set and fold (defaults)")
    lines.append("")
    lines.append("| set | tune | validate | all | featdet paper (all) |")
    lines.append("|---|---|---|---|---|")
    d, p = result["stats"]["default"], result["stats"].get("paper", {})
    for set_name in SET_ORDER:
        if set_name not in d:
            continue
        cells = [_fold_cell(d[set_name][f]) if f in d[set_name] else "–" for f in FOLDS + ["all"]]
        pa = p.get(set_name, {}).get("all")
        lines.append(f"| {set_name} | " + " | ".join(cells) + f" | {_fmt(pa['f1']) if pa else '–'} |")
    lines.append("")
    comps = [c for c in COMPETITORS if result["competitor_stats"].get(c)]
    if comps:
        lines.append("### Beside the published detectors (mean F1 on the same clouds: tune / validate / all)")
        lines.append("")
        lines.append("| set | featdet default | " + " | ".join(COMPETITOR_NAMES[c] for c in comps) + " |")
        lines.append("|---|---|" + "---|" * len(comps))
        for set_name in SET_ORDER:
            if not any(set_name in result["competitor_stats"][c] for c in comps):
                continue

            def cell(st):
                return " / ".join(_fmt(st[f]["f1"]) if f in st else "–" for f in FOLDS + ["all"])
            row = [cell(d[set_name])]
            for c in comps:
                st = result["competitor_stats"][c].get(set_name)
                row.append(cell(st) if st else "–")
            lines.append(f"| {set_name} | " + " | ".join(row) + " |")
        lines.append("")
    lines.append("### All metrics per set and fold (defaults: mean Pre / Rec / IoU / F1 / MCC)")
    lines.append("")
    lines.append("| set | fold | Pre | Rec | IoU | F1 | MCC |")
    lines.append("|---|---|---|---|---|---|---|")
    for set_name in SET_ORDER:
        for fold in FOLDS + ["all"]:
            st = d.get(set_name, {}).get(fold)
            if st:
                lines.append(f"| {set_name} | {fold} | " + " | ".join(_fmt(st[k]) for k in METRICS) + " |")
    lines.append("")
    if len(result["stats"]) > 2:
        lines.append("### Ablation (mean F1 per set, tune / validate; each row = the defaults with one lever changed)")
        lines.append("")
        lines.append(f"Rows other than the defaults and the paper ran on {', '.join(result['ablation_sets'])} "
                     "(the noise-free rules also act on the noisy clouds the normal filter made clean).")
        lines.append("")
        sets = [s for s in SET_ORDER if s in d]
        lines.append("| configuration | " + " | ".join(sets) + " | seconds (all clouds) |")
        lines.append("|---|" + "---|" * (len(sets) + 1))
        for label, st in result["stats"].items():
            secs = sum(r["seconds"] for r in result["clouds"][label].values())
            cells = [" / ".join(_fmt(st[s][f]["f1"]) if f in st.get(s, {}) else "–" for f in FOLDS)
                     if s in st else "–" for s in sets]
            lines.append(f"| {label} | " + " | ".join(cells) + f" | {secs:.1f} |")
        lines.append("")
    lines.append("### Per cloud (F1 of the defaults; share labelled / estimated noise in spacings in brackets)")
    lines.append("")
    header = ["cloud", "fold", "default", "paper"] + COMPETITORS
    lines.append("| " + " | ".join(header) + " |")
    lines.append("|" + "---|" * len(header))
    for key, r in result["clouds"]["default"].items():
        pr = result["clouds"].get("paper", {}).get(key)
        row = [key, FOLD_OF[tuple(key.split("/", 1))],
               f"{_fmt(r['f1'])} ({r['labelled']:.3f} / {r['noise_spacings']:.2f})", _fmt(pr["f1"]) if pr else "–"]
        for comp in COMPETITORS:
            c = result["competitors"].get(comp, {}).get(key)
            row.append(_fmt(c["f1"]) if c else "–")
        lines.append("| " + " | ".join(row) + " |")
    lines.append("")
    if result.get("sweep"):
        grid = ", ".join(f"`{k}` in {v}" for k, v in SWEEP_GRID.items())
        lines.append("### Fandisk: defaults against the best setting of a grid")
        lines.append("")
        lines.append(f"Grid: the defaults with {grid} ({np.prod([len(v) for v in SWEEP_GRID.values()])} settings).")
        lines.append("")
        lines.append("| cloud | default | best | gap | best setting |")
        lines.append("|---|---|---|---|---|")
        for key, row in result["sweep"].items():
            cfg = ", ".join(f"{k}={v}" for k, v in row["best_config"].items())
            lines.append(f"| {key} | {_fmt(row['default'])} | {_fmt(row['best'])} | "
                         f"{_fmt(row['best'] - row['default'])} | {cfg} |")
        lines.append("")
    if result["timing"]:
        lines.append(f"### Timings (Fandisk, {next(iter(result['timing'].values()))['points']} points, this machine, shared)")
        lines.append("")
        lines.append("| configuration | seconds | F1 |")
        lines.append("|---|---|---|")
        for label, t in result["timing"].items():
            lines.append(f"| {label} | {t['seconds']:.2f} | {_fmt(t['f1'])} |")
        lines.append("")
    return "\n".join(lines) + "\n"


def summary_line(label, stats) -> str:
    parts = []
    for s, st in stats.items():
        parts.append(f"{s}=" + "/".join(f"{st[f]['f1']:.3f}" for f in FOLDS if f in st)
                     + f"(worst {st['all']['worst']} {st['all']['worst_f1']:.2f})")
    return f"{label:45s} " + " ".join(parts)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sets", help="comma-separated sets (default: all): " + ", ".join(SET_ORDER))
    ap.add_argument("--quick", action="store_true", help="defaults and paper only (no ablation, no timing)")
    ap.add_argument("--no-ablation", action="store_true", help="defaults and paper only")
    ap.add_argument("--full-ablation", action="store_true", help="also the earlier levers, one at a time")
    ap.add_argument("--ablation-sets", default=",".join(ABLATION_SETS),
                    help="sets the ablation rows run on (default: all)")
    ap.add_argument("--fandisk-points", type=int, default=50000)
    ap.add_argument("--timing-points", type=int, default=200000)
    ap.add_argument("--no-docs", action="store_true", help="do not touch docs/benchmarks.md")
    ap.add_argument("--sweep", action="store_true", help="run the Fandisk grid (default vs best)")
    args = ap.parse_args(argv)
    sets = None
    if args.sets:
        sets = [s.strip() for s in args.sets.split(",") if s.strip()]
        unknown = [s for s in sets if s not in SET_ORDER]
        if unknown:
            ap.error(f"unknown set(s) {', '.join(unknown)}; choose from {', '.join(SET_ORDER)}")

    clouds = load_clouds(args.fandisk_points, sets)
    few = args.quick or args.no_ablation
    configs = {"default": {}, "paper": {"preset": "paper"}} if few else dict(ABLATION)
    if args.full_ablation and not few:
        configs = {**{k: v for k, v in configs.items() if k != "paper"}, **MORE_ABLATION, "paper": PAPER_CFG}
    result = {
        "date": _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%d %H:%M UTC"), "commit": commit_label(ROOT),
        "machine": f"{platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}",
        "fandisk_points": args.fandisk_points,
        "folds": {"/".join(k): v for k, v in FOLD_OF.items()},
        "configs": configs, "clouds": {}, "stats": {},
    }
    ablation_sets = {s.strip() for s in args.ablation_sets.split(",") if s.strip()}
    result["ablation_sets"] = sorted(ablation_sets)
    for label, cfg in configs.items():
        t0 = time.perf_counter()
        chosen = clouds if label in ("default", "paper") else [c for c in clouds if c[0] in ablation_sets]
        result["clouds"][label] = run_config(chosen, cfg)
        result["stats"][label] = fold_stats(result["clouds"][label], clouds)
        print(summary_line(label, result["stats"][label]) + f"  ({time.perf_counter() - t0:.0f} s)", flush=True)
    order = ["default"] + [k for k in result["stats"] if k not in ("default", "paper")] + ["paper"]
    result["stats"] = {k: result["stats"][k] for k in order}
    result["competitors"] = competitor_rows(clouds)
    result["competitor_stats"] = {c: fold_stats(rows, clouds) for c, rows in result["competitors"].items()}
    result["sweep"] = fandisk_sweep(clouds) if args.sweep else {}
    for key, row in result["sweep"].items():
        print(f"sweep {key}: default {row['default']:.3f}, best {row['best']:.3f} at {row['best_config']}",
              flush=True)
    result["timing"] = {} if args.quick else timing(args.timing_points)
    for label, t in result["timing"].items():
        print(f"timing {label}: {t['seconds']:.2f} s  F1 {t['f1']:.3f}", flush=True)

    out_dir = ROOT / "bench" / "out"
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "accuracy.json").write_text(json.dumps(result, indent=1, default=float), encoding="utf-8")
    if not args.no_docs:
        replace_section(ROOT / "docs" / "benchmarks.md", "## Accuracy", markdown(result))
    print(f"wrote {out_dir / 'accuracy.json'}" + ("" if args.no_docs else " and docs/benchmarks.md"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
