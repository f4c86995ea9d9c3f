"""Accuracy benchmark: ``python bench/accuracy.py``.

Scores featdet's defaults, the ``paper`` preset, an ablation (the defaults minus each
lever) and every competitor output present, on

- every labelled cloud in ``../shared/data/pcednet/<set>/GT`` (PCEDNet supplementary
  material, Himeur et al., ACM TOG 2022, CC-BY 3.0; label = non-white colour), and
- Fandisk sampled from its mesh (``featdet.mesh.fandisk``) with analytic ground truth
  (sharp edges > 30 degrees, band 1 spacing), noise 0 %, 0.3 %, 1 %, 1.5 %, 2.5 % of
  the bounding-box diagonal, and a non-uniformly sampled version.

The prediction scored is ``detection.labels != 0`` (feature or boundary); a
competitor's is its non-white points. Writes ``bench/out/accuracy.json`` and replaces
the ``## Accuracy`` section of ``docs/benchmarks.md`` (other sections untouched).

Options: ``--quick`` (defaults and paper only, no ablation), ``--fandisk-points N``
(default 50000), ``--timing-points N`` (Fandisk size of the timing runs, default
200000; 0 skips them), ``--no-sweep`` (skip the Fandisk grid of "defaults vs the best
setting"), ``--no-docs``. A full run takes about 11 minutes on this machine's 2 cores,
6 of them in the Fandisk grid (112 settings, some with very wide balls).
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
SET_ORDER = ["abc", "abc_noise_0.04", "shrec", "default", "fandisk"]
FANDISK_NOISE = [0.0, 0.003, 0.01, 0.015, 0.025]
FANDISK_NONUNIFORM = 0.7

#: Clouds the defaults were tuned on; every other cloud is validation only.
TUNING = {
    ("abc", "0133"), ("abc", "7022"), ("abc", "7041"),
    ("abc_noise_0.04", "0133"), ("abc_noise_0.04", "7022"), ("abc_noise_0.04", "7041"),
    ("shrec", "04"),
    ("fandisk", "noise_0.000"), ("fandisk", "noise_0.003"), ("fandisk", "nonuniform"),
}

#: Ablation: the defaults with one lever put back to the paper's behaviour.
PAPER = PRESETS["paper"]
ABLATION = {
    "default": {},
    "- auto alpha (fixed alpha=0.08; 1 round takes alpha/2)": {"alpha_mode": "fixed"},
    "- auto alpha (fixed alpha=0.08, 3 rounds)": {"alpha_mode": "fixed", "rounds": 3},
    "- denoise": {"denoise": 0.0},
    "- density spacing (mean NN)": {"spacing_mode": "nearest"},
    f"- radius {PRESETS['default']['radius']:g} (radius 6)": {"radius": PAPER["radius"]},
    "- no weight (bilateral std)": {"weight": "bilateral"},
    "- single round (3 rounds)": {"rounds": 3},
    "+ boundaries on (eps_b 0.45)": {"boundary_threshold": PAPER["boundary_threshold"]},
    "- saliency floor (0)": {"min_saliency": 0.0},
    "+ bilateral mean weight": {"weight": "bilateral", "weight_statistic": "mean"},
    "- radius_noise (0)": {"radius_noise": 0.0},
    "- wide noise (the 8/16 two-scale estimate)": {"noise_model": "two_scale"},
    "- curvature-corrected noise (plane residual)": {"noise_model": "plane"},
    "- second scale (scale_noise 0)": {"scale_noise": 0.0},
    "- noise margin (0)": {"noise_margin": 0.0},
    "- issue-3 second pass (plane noise, one scale, no margin, denoise 3, radius_noise 0)": {
        "noise_model": "plane", "scale_noise": 0.0, "noise_margin": 0.0, "denoise": 3.0,
        "radius_noise": 0.0},
    "+ radius 2": {"radius": 2.0},
    "+ radius 3": {"radius": 3.0},
    "- issue-3 third pass (the previous defaults: radius 2 + 1 σ̂, 8/16 noise, scale_noise 4.8, "
    "Otsu x 1.25, margin 0.15, boundaries on)": {
        "radius": 2.0, "radius_noise": 1.0, "noise_model": "two_scale", "scale_noise": 4.8,
        "auto_alpha_factor": 1.25, "noise_margin": 0.15, "boundary_threshold": PAPER["boundary_threshold"]},
    "paper": {"preset": "paper"},
}
METRICS = ["precision", "recall", "iou", "f1", "mcc"]


def load_clouds(fandisk_points: int):
    """[(set, name, points, truth, {competitor: pred})]"""
    out = []
    base = shared_data_root() / "pcednet"
    if base.is_dir():
        for set_dir in sorted(p for p in base.iterdir() if (p / "GT").is_dir()):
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
    try:
        for noise in FANDISK_NOISE:
            c = fandisk(fandisk_points, noise=noise, seed=1)
            out.append(("fandisk", f"noise_{noise:.3f}", c.points, c.feature, {}))
        c = fandisk(fandisk_points, noise=0.0, seed=1, nonuniform=FANDISK_NONUNIFORM)
        out.append(("fandisk", "nonuniform", c.points, c.feature, {}))
    except FileNotFoundError as exc:
        print(f"warning: {exc}; Fandisk skipped", file=sys.stderr)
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
        rows[f"{set_name}/{name}"] = s
    return rows


def set_means(rows, clouds, which=None):
    """{set: {metric: mean}} over the clouds of each set (which: 'tuning'|'validation'|None)."""
    out = {}
    for set_name in SET_ORDER:
        keys = [f"{s}/{n}" for s, n, *_ in clouds if s == set_name
                and (which is None or ((s, n) in TUNING) == (which == "tuning"))]
        keys = [k for k in keys if k in rows]
        if keys:
            out[set_name] = {m: float(np.mean([rows[k][m] for k in keys])) for m in METRICS}
            out[set_name]["n"] = len(keys)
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


def markdown(result) -> str:
    lines = ["## Accuracy", ""]
    lines.append(f"Generated by `python bench/accuracy.py` on {result['date']} at commit "
                 f"`{result['commit']}` ({result['machine']}). Machine-readable: `bench/out/accuracy.json`.")
    lines.append("")
    lines.append("Data: the labelled clouds of PCEDNet's supplementary material (Himeur, Lejemble, "
                 "Pellegrini, Paulin, Barthe, Mellado, *PCEDNet*, ACM TOG 41(1), 2022; "
                 "STORM-IRIT/pcednet-supp, CC-BY 3.0), label = non-white colour, competitors' "
                 "outputs scored by the same code; and Fandisk sampled from its mesh "
                 f"({result['fandisk_points']} points, truth = within 1 spacing of an edge sharper "
                 "than 30 degrees; noise in % of the bounding-box diagonal; `nonuniform` = density "
                 f"varying {FANDISK_NONUNIFORM} along x). Prediction = feature or boundary.")
    lines.append("")
    lines.append("**Tuning / validation split.** Defaults were chosen on the tuning clouds only: "
                 + ", ".join(f"`{s}/{n}`" for s, n in sorted(TUNING))
                 + " (plus the analytic cube of `featdet.synthetic`). Every other cloud "
                 "(`abc/7033`, `abc/7043`, the same two noisy, `shrec/11`, `shrec/15`, all of "
                 "`default`, Fandisk 1 %, 1.5 %, 2.5 %) is validation. Caveat: a first "
                 "exploration (ranking quality at the best threshold per cloud) printed every "
                 "cloud; the parameter choices used the tuning means.")
    lines.append("")
    # main table
    lines.append("### Mean F1 per set")
    lines.append("")
    header = ["set", "n", "featdet default", "featdet paper"] + [COMPETITOR_NAMES[c] for c in COMPETITORS]
    lines.append("| " + " | ".join(header) + " |")
    lines.append("|" + "---|" * len(header))
    for set_name in SET_ORDER:
        d = result["means"]["default"].get(set_name)
        if not d:
            continue
        p = result["means"]["paper"][set_name]
        row = [set_name, str(d["n"]), f"**{_fmt(d['f1'])}**", _fmt(p["f1"])]
        for comp in COMPETITORS:
            cm = result["competitor_means"].get(comp, {}).get(set_name)
            row.append(_fmt(cm["f1"]) if cm else "–")
        lines.append("| " + " | ".join(row) + " |")
    lines.append("")
    lines.append("Tuning vs validation (mean F1 of the defaults): " + "; ".join(
        f"{s}: {_fmt(result['means_tuning'][s]['f1']) if s in result['means_tuning'] else '–'} / "
        f"{_fmt(result['means_validation'][s]['f1']) if s in result['means_validation'] else '–'}"
        for s in SET_ORDER if s in result["means"]["default"]) + ".")
    lines.append("")
    # all metrics per set
    lines.append("### All metrics per set (mean Pre / Rec / IoU / F1 / MCC)")
    lines.append("")
    lines.append("| set | method | Pre | Rec | IoU | F1 | MCC |")
    lines.append("|---|---|---|---|---|---|---|")
    for set_name in SET_ORDER:
        for label, means in [("featdet default", result["means"]["default"]), ("featdet paper", result["means"]["paper"])] + [
                (COMPETITOR_NAMES[c], result["competitor_means"].get(c, {})) for c in COMPETITORS]:
            m = means.get(set_name)
            if m:
                lines.append(f"| {set_name} | {label} | " + " | ".join(_fmt(m[k]) for k in METRICS) + " |")
    lines.append("")
    # ablation
    if len(result["means"]) > 2:
        lines.append("### Ablation (mean F1 per set; each row = the defaults with one lever changed)")
        lines.append("")
        sets = [s for s in SET_ORDER if s in result["means"]["default"]]
        lines.append("| configuration | " + " | ".join(sets) + " | seconds (all clouds) |")
        lines.append("|---|" + "---|" * (len(sets) + 1))
        for label in result["means"]:
            m = result["means"][label]
            secs = sum(r["seconds"] for r in result["clouds"][label].values())
            lines.append(f"| {label} | " + " | ".join(_fmt(m[s]["f1"]) for s in sets) + f" | {secs:.1f} |")
        lines.append("")
    # per cloud
    lines.append("### Per cloud (F1; default alpha chosen in brackets)")
    lines.append("")
    header = ["cloud", "default", "paper"] + COMPETITORS
    lines.append("| " + " | ".join(header) + " |")
    lines.append("|" + "---|" * len(header))
    for key, d in result["clouds"]["default"].items():
        p = result["clouds"]["paper"][key]
        row = [key + (" (tuning)" if tuple(key.split("/", 1)) in TUNING else ""),
               f"{_fmt(d['f1'])} ({d['alpha_used']:.3f})", _fmt(p["f1"])]
        for comp in COMPETITORS:
            r = result["competitors"].get(comp, {}).get(key)
            row.append(_fmt(r["f1"]) if r else "–")
        lines.append("| " + " | ".join(row) + " |")
    lines.append("")
    if result.get("sweep"):
        grid = ", ".join(f"`{k}` in {v}" for k, v in SWEEP_GRID.items())
        lines.append("### Fandisk: defaults against the best setting of a grid")
        lines.append("")
        lines.append(f"Grid: the defaults with {grid} ({np.prod([len(v) for v in SWEEP_GRID.values()])} "
                     "settings). Goal: the defaults within 0.05 of the best.")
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


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="defaults and paper only (no ablation)")
    ap.add_argument("--fandisk-points", type=int, default=50000)
    ap.add_argument("--timing-points", type=int, default=200000)
    ap.add_argument("--no-docs", action="store_true", help="do not touch docs/benchmarks.md")
    ap.add_argument("--no-sweep", action="store_true", help="skip the Fandisk grid (default vs best)")
    args = ap.parse_args(argv)

    clouds = load_clouds(args.fandisk_points)
    configs = {"default": {}, "paper": {"preset": "paper"}} if args.quick else dict(ABLATION)
    result = {
        "date": _dt.date.today().isoformat(), "commit": commit_label(ROOT),
        "machine": f"{platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}",
        "fandisk_points": args.fandisk_points,
        "tuning": sorted("/".join(k) for k in TUNING),
        "configs": configs, "clouds": {}, "means": {},
    }
    for label, cfg in configs.items():
        t0 = time.perf_counter()
        result["clouds"][label] = run_config(clouds, cfg)
        result["means"][label] = set_means(result["clouds"][label], clouds)
        print(f"{label:40s} " + " ".join(f"{s}={m['f1']:.3f}" for s, m in result["means"][label].items())
              + f"  ({time.perf_counter() - t0:.0f} s)", flush=True)
    # "default" and "paper" first in the tables
    order = ["default"] + [k for k in result["means"] if k not in ("default", "paper")] + ["paper"]
    result["means"] = {k: result["means"][k] for k in order}
    result["means_tuning"] = set_means(result["clouds"]["default"], clouds, "tuning")
    result["means_validation"] = set_means(result["clouds"]["default"], clouds, "validation")
    result["competitors"] = competitor_rows(clouds)
    result["competitor_means"] = {c: set_means(rows, clouds) for c, rows in result["competitors"].items()}
    result["sweep"] = {} if args.no_sweep else fandisk_sweep(clouds)
    for key, row in result["sweep"].items():
        print(f"sweep {key}: default {row['default']:.3f}, best {row['best']:.3f} at {row['best_config']}",
              flush=True)
    result["timing"] = timing(args.timing_points)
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
