# Long file: one validated field per parameter (with its description and example) and the presets beside them
"""The detection parameters: one validated model shared by the library, CLI and API.

Constraints are declared once, on the pydantic fields (``ge``/``gt``/``le``/``lt``,
``Literal`` choices); :func:`parse_params` turns any validation failure into one
message template, in the spirit of scikit-learn's parameter validation::

    The 'alpha' parameter must be in (0, 1). Got 7 instead.

Lengths (``radius``, ``mu_p``) are multiples of the mean point spacing r̄ unless
``length_unit="absolute"``; :meth:`DetectParams.resolve` turns them into lengths.

Presets fill every parameter the caller did not give: ``default`` is featdet's
tuned set, ``paper`` the values recommended in the paper (Section 4.1), run exactly
as printed.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any, Literal, TypeVar

import annotated_types as at
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from .errors import ParameterError

M = TypeVar("M", bound=BaseModel)

#: Smallest ``tile_points`` (a smaller tile would be mostly halo).
MIN_TILE_POINTS = 1000
#: Neighbours among which ``feature_support`` counts a feature point's fellow features
#: (featdet.levers.creases.SUPPORT_K; tests/test_params.py ties the two): its upper bound.
#: Stated here, not imported, since this module loads without NumPy (featdet._process).
SUPPORT_K = 32

#: Values each preset gives to the parameters the caller leaves out.
PRESETS: dict[str, dict[str, Any]] = {
    # The paper's recommended values (Section 4.1): r in [5, 10] r̄, mu_n in
    # [0.07, 0.25], mu_p in [0.2, 0.8] r̄, gamma in [0.15, 0.25], eps_b in [0.3, 0.6];
    # and the paper's behaviour for every accuracy lever (fixed alpha, no
    # denoising, standard deviations in the weight, a radius that ignores noise).
    "paper": {
        "alpha": 0.08,
        "gamma": 0.2,
        "radius": 6.0,
        "mu_n": 0.15,
        "mu_p": 0.5,
        "weight": "bilateral",
        "boundary_threshold": 0.45,
        "boundary_radius": 0.0,
        "rounds": 3,
        "min_saliency": 0.0,
        "alpha_mode": "fixed",
        "auto_alpha_factor": 1.25,
        "denoise": 0.0,
        "denoise_mode": "clip",
        "filter_reach": "off",
        "denoise_faces": "off",
        "face_edges": "off",
        "face_edges_smooth": False,
        "face_edges_fit": "filtered",
        "face_edges_support": "off",
        "declined_walls": "off",
        "declined_lines": False,
        "declined_cut": "otsu",
        "declined_support": False,
        "slab_labels": "off",
        "weight_statistic": "std",
        "radius_noise": 0.0,
        "spacing_mode": "nearest",
        "noise_model": "plane",
        "scale_noise": 0.0,
        "scale_filtered": False,
        "noise_margin": 0.0,
        "walls": "off",
        "wall_noise": "spread",
        "cut_separation": 0.0,
        "crease_band": 0.0,
        "crease_neighbours": 32,
        "crease_floor": 0.0,
        "crease_corners": False,
        "crease_faces": False,
        "crease_faces_smooth": False,
        "crease_faces_narrow": False,
        "smooth_residual": 0.0,
        "feature_support": 0,
        "ridge_band": 0.0,
    },
}
# featdet's defaults: chosen on the tuning half of the labelled clouds and
# checked on the other half; docs/method.md "Accuracy levers" gives the why
# and docs/benchmarks.md the measured effect of each.
PRESETS["default"] = {
    **PRESETS["paper"],
    # Thin CAD edges: the labelled edge bands are ~3 spacings wide; a ball of 1.6
    # spacings (~8 points) localises them and resolves detail 2 spacings apart (SHREC),
    # a 6 r̄ ball smears them over 12 spacings. Noise widens it (radius_noise below).
    "radius": 1.6,
    # Spacing = sqrt(area per point), not the nearest-neighbour distance (which halves
    # on randomly sampled clouds and would leave ~4 points in the ball).
    "spacing_mode": "density",
    # Boundaries off (boundary_threshold 1): no labelled set counts a rim as an edge,
    # and on the open ones (SHREC 04 and 11, TwoPlane90) the rims cost 0.02 (SHREC)
    # and 0.05 (PCEDNet default) mean F1. Open scans ask for them with
    # boundary_threshold 0.45 (the paper's value; the paper preset has them on). The
    # tensor then needs a wider ball than the small default radius: 2r = 4 spacings
    # finds 58 % of an open disk's rim, 6 spacings 80 %+.
    "boundary_threshold": 1.0,
    "boundary_radius": 6.0,
    # The bilateral weight's standard deviations peak beside a thin edge, not on it.
    "weight": "none",
    # Splitting rounds grow δ beside edges; one round = a threshold on δ⁰.
    "rounds": 1,
    # alpha from the saliency distribution (Otsu's threshold) instead of a fixed 8 %.
    "alpha_mode": "auto",
    "auto_alpha_factor": 1.0,
    # Noise-clipped projection by at most 4 σ̂ before everything else. σ̂ is the
    # curvature-corrected two-scale estimate on 16 and 32 neighbours ('wide'): ~0 on
    # noise-free curved shapes, and unlike the 8/16 one it still grows once the noise
    # nears the spacing (ABC with noise 0.04: 0.39 h; Fandisk 0.3 %: 0.47 h, 1 %: 0.59 h).
    "denoise": 4.0,
    # ...as a bilateral normal filter and the points moved onto their own face's filtered
    # planes (featdet/levers/denoise.py); the detection then runs on the filtered cloud
    # with its own noise estimate (the clean path where it reads no noise).
    "denoise_mode": "normal_filter",
    # ...whose position update reads only the neighbours within the clip's limit (denoise x the
    # noise) of the point's filtered tangent plane: a nearby sheet whose aligned normals agree
    # (a thin wall's far face) no longer pulls it off its face (docs/method.md, ninth pass).
    "filter_reach": "off",
    # ...and the filtered points of each face moved onto the surface fitted to the whole face
    # (a plane or a quadric height field; featdet/levers/faces.py; docs/method.md, tenth pass).
    "denoise_faces": "planes",
    # ...and where the noise moves points in the faces' planes too (isotropic, as the sampling's
    # short pairs tell: featdet/levers/tangential.py), a point whose input lies near the line of two
    # faces of its row is also a feature (docs/method.md, eleventh and twelfth passes; 'union',
    # whatever the noise's direction, loses on noisy ABC, whose noise is along the normal).
    "face_edges": "tangential",
    # ...but not, measured, the faces' veto of the features whose row they hold with no sharp pair
    # (+0.002 on cadset noisy's filtered clouds: docs/method.md, thirteenth pass).
    "face_edges_smooth": False,
    # ...with the lines read from the faces' planes (offset and tilt) refitted to their points' input
    # positions, which carry only the noise, rather than to the filter's, which it rounds near the
    # edges; their curvature kept from the filtered fit (docs/method.md, fourteenth pass).
    "face_edges_fit": "input",
    # ...from the face pairs whose angle exceeds 30° by twice its standard error (each face's tilt as its
    # points' input positions determine it): a narrow strip of a curved surface, whose tilt its few points
    # hardly fix, makes no line (docs/method.md, fifteenth pass).
    "face_edges_support": "off",
    # On a noisy cloud the filter declines, thin walls denoised as two-surface regions (whole-region
    # slabs) when they are what declined it: cadset noisy's walled parts gain, nothing else moves
    # (docs/method.md, twelfth pass; tiled runs fit each tile's part of a region: featdet/tiling/slabs.py).
    "declined_walls": "slabs",
    # ...and where the slabs decline too and the clip runs, the face-pair lines of the slabs' surfaces
    # (fitted for the wall-share gate anyway) label as face_edges does on the filtered clouds: the
    # clipped parts' missed edges (docs/method.md, fourteenth pass).
    "declined_lines": True,
    # ...and there the cut raised against the saliency of the slabs' own face points (whose whole row
    # lies on one surface): the curved parts' unimodal δ⁰ put Otsu's cut in the faces' mode
    # (docs/method.md, thirteenth and fifteenth passes).
    "declined_cut": "faces",
    # Off: feature_support's rule on the clipped clouds' final labels gains on cadset noisy's tune clipped
    # parts (0.410 -> 0.429) but loses on validate (0.4783 -> 0.4778; abc_noise 7043 0.470 -> 0.447):
    # docs/method.md, sixteenth pass.
    "declined_support": False,
    # On a cloud declined_walls='slabs' moved, the labels are read against its walls: no feature whose ball
    # lies on one wall away from its rim, and the band about the labels' line as wide as the input's noise
    # makes the truth's (docs/method.md, sixteenth pass).
    "slab_labels": "wall_band",
    "noise_model": "wide",
    # Noisy clouds: a ball of 1.6 spacings + 1.8 σ̂ (2.3 spacings on ABC with noise
    # 0.04, 2.7 on Fandisk at 1 %), and a feature must stay salient at a second, wider
    # scale r·(1 + 2 σ̂/h) (about 1.7 r on noisy CAD parts), which averages the noise
    # out; on clean clouds σ̂ = 0 and both are inert.
    "radius_noise": 1.8,
    "scale_noise": 2.0,
    # ...and on a cloud the normal filter made clean, with the input's noise: the filtered points keep a
    # residual of it that the base scale reads as shape (cadset noisy and noisy ABC up on both folds;
    # not on the declined walls' slabs, where it loses: docs/method.md, thirteenth pass).
    "scale_filtered": True,
    # ...and the auto cut sits 0.25 σ̂ above factor x Otsu.
    "noise_margin": 0.25,
    # A point whose saliency is below 1% of the spacing lies on a flat patch: with a
    # fixed alpha the paper still labels alpha*M such points on a plane; we do not.
    "min_saliency": 0.01,
    # Thin walls (1-2 spacings): a ball keeps its point's own face (featdet/levers/sheets.py).
    "walls": "split",
    # ...and a wall point's noise is its own face's, with the face's curvature removed by
    # the two-scale rule (a curved wall's face is not flat: tm_round read 0.12 h of noise).
    "wall_noise": "two_scale",
    # Otsu's split must explain >= 70 % of the variance of delta (a unimodal sample's best
    # split explains <= 68 %): else the cut is taken again on the tail (curved shapes with
    # few sharp edges; featdet.levers.adaptive.separated_otsu).
    "cut_separation": 0.7,
    # Points near the cut on a crease of two flat faces (>= 30 deg) are features iff within
    # 0.6 spacings of the faces' line (featdet/levers/creases.py): the labelled bands are 0.8 mean
    # NN spacings = 0.63 h either side of the line on the evenly sampled cadset clouds.
    "crease_band": 0.6,
    # ...the two faces fitted to the 20 nearest neighbours (a patch of ~2.5 local spacings, not
    # ~3: detail 2-3 spacings apart, as on small printed parts, then stays out of it).
    "crease_neighbours": 20,
    # ...and below the window down to half the cut, a two-plane crease whose 32 neighbours leave
    # 1/2-2x the quadric residual of a V of its angle (not a bend, not a corner) is a feature
    # within the band (featdet/levers/creases.py; docs/method.md, seventh pass).
    "crease_floor": 0.5,
    # ...and in the window, a point with no two-plane fit whose 32 neighbours are three flat faces
    # (a corner) is a feature iff within the band of one of their edges present at the point
    # (featdet/levers/creases.py; docs/method.md, ninth pass).
    "crease_corners": True,
    # ...and on a noise-free cloud, the whole cloud's faces (regions grown by height, quadric fits)
    # decide a window point by its distance to the line where two of its row's faces meet at >= 30
    # degrees, and add any point within the band of one (featdet/levers/face_creases.py; docs/method.md,
    # eleventh and twelfth passes; compiled: ~+0.4 CPU-s at 200K points).
    "crease_faces": True,
    # ...and with crease_faces, a point whose 32 neighbours all lie on faces meeting at < 30 degrees
    # only (a fillet, sub-30-degree facets: the dihedral rule's no edge) is no feature, whatever its
    # saliency (docs/method.md, twelfth pass).
    "crease_faces_smooth": True,
    # ...and with crease_faces, the points no face took grow faces of their own (a chamfer or a step
    # narrower than a normal's patch: docs/method.md, twelfth pass).
    "crease_faces_narrow": True,
    # ...and a feature whose 32 neighbours fit one quadric height field to < 0.03 spacings
    # RMS (a 20-degree crease leaves 0.031-0.045) is on a smooth surface: no feature.
    "smooth_residual": 0.03,
    # ...and a feature point with fewer than 3 other features among its 32 nearest neighbours
    # (a band one point wide holds ~6, its end ~3) is on no curve of features: no feature
    # (featdet/levers/creases.py; docs/method.md, eighth pass).
    "feature_support": 3,
    # Noisy clouds: a feature point must lie within 0.8 spacings (the labelled band's
    # half-width) of the ridge of saliency across its crease (featdet/levers/ridge.py).
    "ridge_band": 0.8,
}


class DetectParams(BaseModel):
    """Parameters of :func:`featdet.detect`. Unknown keys are rejected."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    preset: Literal["default", "paper"] = Field(
        "default",
        description="Parameter set that fills every parameter not given: 'default' "
        "(featdet's tuned values) or 'paper' (the paper's recommended values).",
        examples=["default"],
    )
    alpha: float = Field(
        PRESETS["default"]["alpha"],
        gt=0,
        lt=1,
        description="Share of the points reported as features (Algorithm 1's alpha).",
        examples=[0.08],
    )
    gamma: float = Field(
        PRESETS["default"]["gamma"],
        ge=0,
        lt=1,
        description="Share of the remaining candidates dropped as non-features each round.",
        examples=[0.2],
    )
    radius: float = Field(
        PRESETS["default"]["radius"],
        gt=0,
        description="Neighbourhood radius r, in multiples of the mean spacing "
        "(or a length with length_unit='absolute').",
        examples=[6.0],
    )
    mu_n: float = Field(
        PRESETS["default"]["mu_n"],
        gt=0,
        le=10,
        description="Scale of the normal-deviation weight exp(rho/mu_n), in radians.",
        examples=[0.15],
    )
    mu_p: float = Field(
        PRESETS["default"]["mu_p"],
        gt=0,
        description="Scale of the plane-distance weight exp(pi/mu_p), in multiples of "
        "the mean spacing (or a length with length_unit='absolute').",
        examples=[0.5],
    )
    weight: Literal["bilateral", "normal", "position", "none"] = Field(
        PRESETS["default"]["weight"],
        description="Saliency weight k: 'bilateral' (the paper's exp(rho/mu_n)*exp(pi/mu_p)), "
        "only its 'normal' or 'position' factor, or 'none' (k = 1).",
        examples=["bilateral"],
    )
    boundary_threshold: float = Field(
        PRESETS["default"]["boundary_threshold"],
        gt=0,
        le=1,
        description="Boundary score B above which a point is a boundary point "
        "(B never reaches 1, so 1 turns boundary detection off).",
        examples=[0.45],
    )
    min_saliency: float = Field(
        PRESETS["default"]["min_saliency"],
        ge=0,
        description="Saliency delta at or below which a point is never a feature, in "
        "multiples of the mean spacing (or a length with length_unit='absolute'); 0 = the paper.",
        examples=[0.01],
    )
    boundary_radius: float = Field(
        PRESETS["default"]["boundary_radius"],
        ge=0,
        description="Radius r_b of the boundary tensor, in multiples of the spacing (or a length "
        "with length_unit='absolute'); 0 = 2 x radius, the paper's rule.",
        examples=[6.0],
    )
    rounds: int = Field(
        PRESETS["default"]["rounds"],
        ge=1,
        le=10,
        description="Maximum number of structure-to-detail rounds (the paper uses 3).",
        examples=[3],
    )
    normals: Literal["estimate", "input"] = Field(
        "estimate",
        description="'estimate' normals by PCA with MST orientation, or use the "
        "normals stored in the 'input' file.",
        examples=["estimate"],
    )
    k_normals: int = Field(
        16,
        ge=3,
        le=200,
        description="Number of nearest neighbours for PCA normals and MST orientation.",
        examples=[16],
    )
    length_unit: Literal["spacing", "absolute"] = Field(
        "spacing",
        description="Unit of radius and mu_p: multiples of the mean spacing, or absolute lengths.",
        examples=["spacing"],
    )
    splitting: Literal["sweep", "naive"] = Field(
        "sweep",
        description="Neighbourhood-splitting kernel: the O(K log K) angular 'sweep' or the "
        "O(K^2) 'naive' reference (same result, slower).",
        examples=["sweep"],
    )
    alpha_mode: Literal["fixed", "auto"] = Field(
        PRESETS["default"]["alpha_mode"],
        description="How alpha is chosen: 'fixed' uses the alpha parameter (the paper); "
        "'auto' reads it off the first-round saliency distribution: the share of points "
        "with delta > auto_alpha_factor x Otsu's threshold (and > min_saliency).",
        examples=["auto"],
    )
    auto_alpha_factor: float = Field(
        PRESETS["default"]["auto_alpha_factor"],
        gt=0,
        le=10,
        description="With alpha_mode='auto': the saliency cut as a multiple of Otsu's "
        "threshold of delta (1 = Otsu; larger = fewer, surer features).",
        examples=[1.25],
    )
    denoise: float = Field(
        PRESETS["default"]["denoise"],
        ge=0,
        le=20,
        description="Noise-clipped projection before detection: each point moves towards "
        "its k_normals-NN plane by at most denoise x the estimated noise (see noise_model); "
        "0 = off (the paper). Removes noise, keeps sharp edges.",
        examples=[4.0],
    )
    denoise_mode: Literal["clip", "normal_filter"] = Field(
        PRESETS["default"]["denoise_mode"],
        description="How denoise (> 0, on a noisy cloud) denoises: 'clip' = the noise-clipped "
        "projection; 'normal_filter' = bilateral normal filtering, then each point moved onto "
        "its own face's filtered tangent planes, and the noise re-estimated on the result "
        "(the clip factor is then unused); it falls back to 'clip' when the normals scatter more "
        "than sin(15 deg) (too noisy to keep a 30-degree crease's faces apart).",
        examples=["normal_filter"],
    )
    filter_reach: Literal["noise", "off"] = Field(
        PRESETS["default"]["filter_reach"],
        description="With denoise_mode='normal_filter': 'noise' = the position update moves a point "
        "only towards the neighbours within denoise x the estimated noise of its filtered tangent "
        "plane (what noise can give a point of its own face; a thin wall's far face, whose aligned "
        "normals agree, is left out); 'off' = every neighbour the normal weight admits.",
        examples=["noise"],
    )
    denoise_faces: Literal["planes", "off"] = Field(
        PRESETS["default"]["denoise_faces"],
        description="With denoise_mode='normal_filter', after the filter: 'planes' = regions of "
        "near-coplanar filtered points grown over the k-NN graph (normals within 15 deg of the "
        "region's plane, heights within denoise x the estimated noise); each region of at least "
        "k_normals + 1 points whose fitted surface (a quadric height field over its plane) leaves at "
        "most the estimated noise is a face, and its points move onto it along the plane's normal; "
        "the points of no face join their neighbours' face nearest to their input position (within "
        "2 x the noise). 'off' = the filtered points as they are.",
        examples=["planes"],
    )
    face_edges: Literal["union", "tangential", "off"] = Field(
        PRESETS["default"]["face_edges"],
        description="With denoise_faces='planes', on a cloud the filter ran on (tiled: each tile's faces), "
        "on a cloud declined_walls='slabs' moved (its surfaces are the faces, the noise read off them) "
        "and, with declined_lines, clipped clouds whose slabs declined (the slabs' surfaces): "
        "'union' = a point whose k_normals + 1 nearest neighbours hold points of two faces whose "
        "normals (at the point's foot on each) meet at >= 30 degrees is also a feature when its input "
        "position lies within hypot(crease_band, sqrt(2) x the noise measured on the faces) of the line "
        "of their tangent planes (a point at the band's edge, displaced by the noise across the line); "
        "'tangential' = the same union only when the noise measured in the faces' planes (from how "
        "regular the sampling is) is at least half that along their normals (isotropic rather than "
        "normal-only noise), within hypot(crease_band, sqrt(2) x the in-plane noise); "
        "'off' = the saliency decides alone.",
        examples=["union"],
    )
    face_edges_smooth: bool = Field(
        PRESETS["default"]["face_edges_smooth"],
        description="With face_edges (not 'off'), on a cloud the filter ran on: a feature whose k_normals + 1 "
        "nearest neighbours (input positions) all lie on the face projection's faces, no two of which meet "
        "at >= 30 degrees near it (one face, or faces that continue each other: a curved part's strips; the "
        "angle is unoriented, so antiparallel faces hold no pair), is no feature whatever its saliency "
        "(not crease_faces_smooth's rule, which needs two faces and tests folds; applied whether or not "
        "the union applies; not on the declined walls' slabs, whose two faces are antiparallel).",
        examples=[True],
    )
    face_edges_fit: Literal["input", "filtered"] = Field(
        PRESETS["default"]["face_edges_fit"],
        description="With face_edges (not 'off'), on a cloud the filter ran on: the surfaces whose lines "
        "face_edges reads. 'input' = each face of the face projection with the linear part of its height field "
        "(offset and tilt over the same plane) refitted by least squares to the input positions of its points, "
        "which carry only the noise, its curvature kept from the projection's fit; 'filtered' = the face as the "
        "projection fitted it, to the filter's positions (which the filter rounds near an edge, where the lines "
        "are read). Not on the declined walls' slabs (their surfaces are fitted to the input positions already).",
        examples=["filtered"],
    )
    face_edges_support: Literal["dihedral", "off"] = Field(
        PRESETS["default"]["face_edges_support"],
        description="With face_edges (not 'off'), on a cloud the filter ran on: which face pairs' lines count. "
        "'dihedral' = only a pair whose angle at the point's feet exceeds 30 degrees by 2 standard errors of "
        "that angle, the error propagated from each face's height field as if fitted by least squares to its "
        "points' input positions with the noise measured on the faces (a narrow strip of a curved surface, "
        "whose extrapolated normal its few points hardly determine, makes no line; tiled: each tile's faces "
        "and noise); 'off' = every pair meeting at >= 30 degrees. Not on the declined walls' slabs.",
        examples=["dihedral"],
    )
    declined_walls: Literal["slabs", "off"] = Field(
        PRESETS["default"]["declined_walls"],
        description="With denoise_mode='normal_filter', on a noisy cloud whose normals the filter "
        "declines: 'slabs' = regions grown over the k-NN graph by the 65-neighbour PCA normals "
        "(within 15 deg) and heights (within denoise x the noise), each fitted by one quadric surface or, "
        "where its heights are two groups (Otsu's split explains "
        "> 0.70 of their variance), by two (a thin wall's faces); then the points of no surface are "
        "regrown among themselves (their own 17-neighbour normals) and each region of >= 17 points is a "
        "plane when it leaves at most sqrt(2) x the noise read off the surfaces, as the surfaces do; every "
        "point moves onto its own surface, except the points on a sheet's outline (a thin wall's rim, a "
        "plate's edge or hole: their 17- and 65-neighbour rows one-sided), which keep their input positions; "
        "the detection runs on the moved cloud when slab surfaces hold >= 25 % of the "
        "points and the moved cloud reads no noise; otherwise, and with 'off', the clipped projection. "
        "Tiled runs (tile_points) fit each tile's part of a region that spans tiles.",
        examples=["off"],
    )
    declined_lines: bool = Field(
        PRESETS["default"]["declined_lines"],
        description="With declined_walls='slabs' and face_edges (not 'off'), on a noisy cloud the filter declines "
        "whose slabs decline too (the clipped projection denoises it): face_edges' rule with the face-pair "
        "lines of the slabs' surfaces (fitted for the wall-share gate; the noise read off them), as on a "
        "cloud the slabs moved: a point whose input lies near the line of two of its row's surfaces meeting "
        "at >= 30 degrees is also a feature ('tangential': only where the noise is isotropic rather than "
        "normal-only), added after the ridge band (which thins the cut's features alone: the lines carry their "
        "own band). False = the saliency decides alone.",
        examples=[False],
    )
    declined_cut: Literal["otsu", "faces"] = Field(
        PRESETS["default"]["declined_cut"],
        description="With alpha_mode='auto', on a noisy cloud the normal filter declines and the clipped projection "
        "denoises after declined_walls='slabs' declined too: 'faces' = the saliency cut raised to the one that "
        "maximises the F1 estimated against the cloud's own face points, those whose whole k_normals + 1 row lies on "
        "one surface of the slabs' fit (the cloud read as E edge points and N - E points distributed as that null; "
        "E the largest excess of the points above a cut over the null's expected share); never lowered below the "
        "Otsu cut. 'otsu' = Otsu's cut (+ noise_margin) alone. Tiled runs (tile_points) read the face points "
        "of each slab tile's part of a surface.",
        examples=["faces"],
    )
    declined_support: bool = Field(
        PRESETS["default"]["declined_support"],
        description="With feature_support > 0 and denoise_mode='normal_filter', on a noisy cloud the filter "
        "declines and the clipped projection denoises (declined_walls' slabs declined too): feature_support's rule "
        "on the final features (after the ridge band and declined_lines' lines), at the input positions: a feature "
        f"with fewer than feature_support other features among its {SUPPORT_K} nearest neighbours is none (a "
        "filtered or slab-moved cloud that reads noise-free takes the rule on the clean path already; a clipped "
        "one reads noisy and otherwise never does). Tiled runs apply it to the whole cloud's labels, as untiled. "
        "False = the clipped clouds keep unsupported features.",
        examples=[False],
    )
    slab_labels: Literal["off", "band", "wall_band"] = Field(
        PRESETS["default"]["slab_labels"],
        description="On a cloud declined_walls='slabs' moved (tiled runs: each slab tile's walls): "
        "'band' = every input point within hypot(crease_band, sqrt(2) x the noise read off the slabs' surfaces) "
        "of the features' own line (each feature projected onto the principal line of the features within two "
        "ball radii of it) is a feature; 'wall_band' = first no feature whose whole ball lies on its own wall "
        "(either of a slab's two surfaces) with no rim point in it, then the band; 'off' = the labels as detected. "
        "Needs face_edges != 'off' (the walls ride on the slabs' face-pair lines: with face_edges='off' it is inert).",
        examples=["wall_band"],
    )
    weight_statistic: Literal["std", "mean"] = Field(
        PRESETS["default"]["weight_statistic"],
        description="Statistic of the normal angles and plane distances in the weight: "
        "'std' (the paper's Eq. 4-5) or 'mean' (peaks on a thin edge, not beside it).",
        examples=["std"],
    )
    spacing_mode: Literal["nearest", "density"] = Field(
        PRESETS["default"]["spacing_mode"],
        description="What the spacing unit of radius, mu_p and min_saliency is: 'nearest' = "
        "the mean nearest-neighbour distance (the paper's r̄), 'density' = sqrt(area per "
        "point) from 16-NN distances, the same for random and regular sampling.",
        examples=["density"],
    )
    radius_noise: float = Field(
        PRESETS["default"]["radius_noise"],
        ge=0,
        le=50,
        description="Radius grown with the estimated noise: r = radius + radius_noise x "
        "noise (noise in the unit of radius), at most 2 x radius; 0 = the radius as given "
        "(the paper).",
        examples=[0.0],
    )
    noise_model: Literal["plane", "two_scale", "wide"] = Field(
        PRESETS["default"]["noise_model"],
        description="Noise estimate used by denoise, radius_noise, scale_noise and noise_margin: "
        "'plane' = median 8-NN plane residual; 'two_scale' = the same with the curvature part "
        "removed (8-NN and 16-NN residuals), ~0 on noise-free curved surfaces; 'wide' = "
        "two_scale on 16 and 32 neighbours, within 1-2.5 x two_scale, 0 when two_scale is "
        "below 0.02 spacings (does not saturate when the noise nears the spacing).",
        examples=["wide"],
    )
    scale_noise: float = Field(
        PRESETS["default"]["scale_noise"],
        ge=0,
        le=50,
        description="Second, wider scale of the saliency: r2 = r x min(1 + scale_noise x noise/spacing, 4); "
        "a point's saliency is r x min(delta_r/r, delta_r2/r2), i.e. it must be salient at both "
        "scales (the auto cut is still read off delta_r); 0 or a noise-free cloud = one scale (the paper; "
        "a cloud the normal filter made noise-free: see scale_filtered).",
        examples=[4.8],
    )
    scale_filtered: bool = Field(
        PRESETS["default"]["scale_filtered"],
        description="With scale_noise and denoise_mode='normal_filter': on a cloud the filter ran on (read "
        "as noise-free after it; not declined_walls' slabs), the second scale with the input's noise in r2 "
        "(the filtered points keep a residual of it, smooth at the base scale): a feature must also be "
        "salient at the wider scale.",
        examples=[True],
    )
    noise_margin: float = Field(
        PRESETS["default"]["noise_margin"],
        ge=0,
        le=20,
        description="With alpha_mode='auto': the saliency cut is raised by noise_margin x the "
        "estimated noise (a length); 0 = no margin.",
        examples=[0.15],
    )
    cut_separation: float = Field(
        PRESETS["default"]["cut_separation"],
        ge=0,
        lt=1,
        description="With alpha_mode='auto': the share of the saliency's variance Otsu's split must "
        "explain (a unimodal sample's best split explains at most about 0.68); while it explains less, "
        "the cut moves to the Otsu threshold of the values above it (at most twice). 0 = plain Otsu.",
        examples=[0.7],
    )
    crease_band: float = Field(
        PRESETS["default"]["crease_band"],
        ge=0,
        le=5,
        description="With alpha_mode='auto' on a noise-free cloud: a point whose saliency is within a factor "
        "1.5 of the cut and whose crease_neighbours nearest neighbours are two flat faces meeting at >= 30 "
        "degrees is a feature iff "
        "it lies within this many spacings of the faces' intersection line (or this length with "
        "length_unit='absolute'); 0 = the cut alone.",
        examples=[0.6],
    )
    crease_neighbours: int = Field(
        PRESETS["default"]["crease_neighbours"],
        ge=8,
        le=64,
        description="With crease_band > 0: the number of nearest neighbours (the point included) the two "
        "faces of the crease test are fitted to.",
        examples=[20],
    )
    crease_floor: float = Field(
        PRESETS["default"]["crease_floor"],
        ge=0,
        le=0.66,
        description="With crease_band > 0: a point whose saliency lies between this fraction of the cut and "
        "the window's lower end (cut / 1.5) is a feature when its crease_neighbours nearest neighbours are "
        "two flat faces meeting at >= 30 degrees, it lies within crease_band of their line, and its 32 "
        "neighbours leave their best quadric between half and twice the residual a V crease of that angle "
        "leaves (a crease, neither a smooth bend read as two planes nor a corner); 0 = off.",
        examples=[0.5],
    )
    crease_corners: bool = Field(
        PRESETS["default"]["crease_corners"],
        description="With crease_band > 0: a point whose saliency lies within a factor 1.5 of the cut and "
        "whose crease_neighbours are not two flat faces is a feature iff its 32 nearest neighbours are three "
        "flat faces (a corner) and it lies within crease_band of one of their edges (two faces meeting at "
        ">= 30 degrees, both within one spacing of the line at the point); elsewhere the cut decides.",
        examples=[True],
    )
    crease_faces: bool = Field(
        PRESETS["default"]["crease_faces"],
        description="With crease_band > 0 on a noise-free cloud (not one the normal filter made clean): "
        "the cloud's faces are grown as regions of coplanar points and fitted quadric height fields; a "
        "point whose 32 nearest neighbours all lie on faces, two of which meet at >= 30 degrees along a "
        "line with points of both within 1.5 spacings of its foot, is a feature iff within crease_band of "
        "that line when its saliency lies within a factor 1.5 of the cut, and is one when within the band "
        "whatever its saliency.",
        examples=[True],
    )
    crease_faces_smooth: bool = Field(
        PRESETS["default"]["crease_faces_smooth"],
        description="With crease_faces: a point whose 32 nearest neighbours all lie on faces, two or more, "
        "every pair of which meets at < 30 degrees near it (or not at all), is no feature whatever its "
        "saliency (the faces see no sharp edge there: a fillet, a curved face's shallow facets).",
        examples=[True],
    )
    crease_faces_narrow: bool = Field(
        PRESETS["default"]["crease_faces_narrow"],
        description="With crease_faces: the points no face took (a face narrower than a normal's patch, "
        "whose blended normals let no region grow) grow regions and faces of their own, from their own "
        "normals over their 8 nearest loose neighbours, before the lines are read.",
        examples=[True],
    )
    smooth_residual: float = Field(
        PRESETS["default"]["smooth_residual"],
        ge=0,
        le=1,
        description="With alpha_mode='auto' on a noise-free cloud: a feature point whose 32 neighbours lie "
        "within this RMS (in spacings, or a length with length_unit='absolute') of one quadric height "
        "field is on a smooth surface (a hole, a fillet) and no feature; 0 = off.",
        examples=[0.03],
    )
    feature_support: int = Field(
        PRESETS["default"]["feature_support"],
        ge=0,
        le=SUPPORT_K,
        description="With alpha_mode='auto' on a noise-free cloud: a feature point with fewer than this many "
        f"other feature points among its {SUPPORT_K} nearest neighbours is no feature (a sharp edge is a curve "
        f"of feature points, ~6 of them among the {SUPPORT_K} on a band one point wide; a lone one or a clump "
        "of two or three is a blip of the saliency); 0 = off. See also declined_support (the clipped clouds).",
        examples=[3],
    )
    ridge_band: float = Field(
        PRESETS["default"]["ridge_band"],
        ge=0,
        le=10,
        description="Noisy clouds (estimated noise > 0): a feature point is kept only within ridge_band "
        "spacings (or a length with length_unit='absolute') of the ridge of saliency across its crease, "
        "the saliency-weighted mean line of its 3-spacing ball; 0 = no thinning (the paper).",
        examples=[0.8],
    )
    walls: Literal["split", "off"] = Field(
        PRESETS["default"]["walls"],
        description="Thin walls: 'split' finds points whose neighbourhood holds two parallel faces "
        "(the best two-group split of the neighbours' heights gives two flat groups, each within a tenth "
        "of their distance) "
        "and keeps only the point's own face in its ball and noise estimate; 'off' = the paper.",
        examples=["split"],
    )
    wall_noise: Literal["two_scale", "spread"] = Field(
        PRESETS["default"]["wall_noise"],
        description="With walls='split': the noise of a point on a thin wall, from its own face only: "
        "'two_scale' = the own face's plane residual with its curvature removed (16 and 32 neighbours, "
        "as noise_model='two_scale'), so that a curved wall reads no noise; 'spread' = the own face's "
        "height spread (includes the face's curvature).",
        examples=["two_scale"],
    )
    seed: int = Field(
        0,
        ge=0,
        le=2**32 - 1,
        description="Seed for anything random (kept for reproducibility).",
        examples=[0],
    )
    tile_points: int = Field(
        0,
        ge=0,
        le=10**10,
        description="Tiled detection of large clouds: a cloud of more points is split into "
        "spatial tiles of at most this many points (plus a halo), detected in parallel with "
        "the whole cloud's spacing, noise and cut, with the same labels as untiled (but for a "
        "few at the cut where denoise_faces, and face_edges, fit a face per tile, and more where "
        "declined_walls fits a thin-walled cloud's regions per tile); 0 = never "
        f"tile, else at least {MIN_TILE_POINTS}. Needs rounds=1 and weight='none' or normals='input'.",
        examples=[0],
    )

    @model_validator(mode="before")
    @classmethod
    def _fill_from_preset(cls, data: Any) -> Any:
        # Parameters the caller leaves out come from the chosen preset.
        if isinstance(data, dict):
            preset = data.get("preset", "default")
            if isinstance(preset, str) and preset in PRESETS:
                data = {**PRESETS[preset], **data}
        return data

    @model_validator(mode="after")
    def _check_lengths(self) -> "DetectParams":
        if self.length_unit == "spacing":
            # Past 50 spacings a neighbourhood holds ~8000 points: certainly a unit mistake.
            for name in ("radius", "mu_p", "min_saliency", "boundary_radius"):
                value = getattr(self, name)
                if value > 50:
                    raise ValueError(
                        f"The {name!r} parameter must be in (0, 50] with length_unit='spacing'. "
                        f"Got {value!r} instead."
                    )
        return self

    @model_validator(mode="after")
    def _check_tiling(self) -> "DetectParams":
        if self.tile_points == 0:
            return self
        if self.tile_points < MIN_TILE_POINTS:
            raise ValueError(
                f"The 'tile_points' parameter must be 0 (no tiling) or at least {MIN_TILE_POINTS}. "
                f"Got {self.tile_points!r} instead."
            )
        if self.rounds != 1:
            # Later rounds rank the candidates of the whole cloud and split neighbourhoods
            # between rankings: one barrier per round, not implemented.
            raise ValueError(
                "The 'tile_points' parameter needs rounds=1 (later rounds rank the whole cloud). "
                f"Got rounds={self.rounds!r} instead."
            )
        if self.weight != "none" and self.normals == "estimate":
            # The weight's normal angles depend on the normals' signs, which the MST
            # orientation sets over the whole cloud (a tile would orient differently).
            raise ValueError(
                "The 'tile_points' parameter needs weight='none' or normals='input': the "
                "weight depends on the sign of estimated normals, which are oriented over the "
                f"whole cloud. Got weight={self.weight!r} instead."
            )
        return self

    def resolve(self, spacing: float) -> "ResolvedParams":
        """Turn relative lengths into absolute ones, given the mean spacing r̄."""
        scale = spacing if self.length_unit == "spacing" else 1.0
        return ResolvedParams(
            **self.model_dump(),
            spacing=float(spacing),
            radius_abs=float(self.radius * scale),
            mu_p_abs=float(self.mu_p * scale),
            min_saliency_abs=float(self.min_saliency * scale),
        )


@dataclass(frozen=True)
class ResolvedParams:
    """:class:`DetectParams` with lengths made absolute for one cloud."""

    preset: str
    alpha: float
    gamma: float
    radius: float
    mu_n: float
    mu_p: float
    weight: str
    boundary_threshold: float
    boundary_radius: float
    min_saliency: float
    rounds: int
    normals: str
    k_normals: int
    length_unit: str
    splitting: str
    seed: int
    tile_points: int
    alpha_mode: str
    auto_alpha_factor: float
    denoise: float
    denoise_mode: str
    filter_reach: str
    denoise_faces: str
    face_edges: str
    face_edges_smooth: bool
    face_edges_fit: str
    face_edges_support: str
    declined_walls: str
    declined_lines: bool
    declined_cut: str
    declined_support: bool
    slab_labels: str
    weight_statistic: str
    radius_noise: float
    spacing_mode: str
    noise_model: str
    scale_noise: float
    scale_filtered: bool
    noise_margin: float
    walls: str
    wall_noise: str
    cut_separation: float
    crease_band: float
    crease_neighbours: int
    crease_floor: float
    crease_corners: bool
    crease_faces: bool
    crease_faces_smooth: bool
    crease_faces_narrow: bool
    smooth_residual: float
    feature_support: int
    ridge_band: float
    spacing: float
    radius_abs: float
    mu_p_abs: float
    min_saliency_abs: float
    #: r_b, the boundary tensor's radius (a length), set by :func:`featdet.detect`.
    boundary_radius_abs: float = 0.0
    #: Estimated noise σ̂ (a length), set by :func:`featdet.detect` (0 until then).
    noise_abs: float = 0.0
    #: r2, the wider scale of ``scale_noise`` (a length; 0 = one scale), set by
    #: :func:`featdet.detect`.
    wide_radius_abs: float = 0.0
    #: The share of feature points actually aimed at: ``alpha``, or the one chosen
    #: from the data with ``alpha_mode='auto'``, as the label rules before the ridge band
    #: leave it (the crease rules' and ``face_edges``' share labelled; the ridge band's
    #: thinning not counted, whichever order it runs in) (set by :func:`featdet.detect`).
    alpha_used: float | None = None
    #: Saliency cut chosen with ``alpha_mode='auto'`` (a length), else None.
    saliency_threshold_abs: float | None = None

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


def _describe_range(meta: list[Any]) -> str | None:
    low = high = None
    low_closed = high_closed = False
    for m in meta:
        if isinstance(m, at.Gt):
            low, low_closed = m.gt, False
        elif isinstance(m, at.Ge):
            low, low_closed = m.ge, True
        elif isinstance(m, at.Lt):
            high, high_closed = m.lt, False
        elif isinstance(m, at.Le):
            high, high_closed = m.le, True
    if low is None and high is None:
        return None
    left = ("[" if low_closed else "(") + (repr(low) if low is not None else "-inf")
    right = (repr(high) if high is not None else "inf") + ("]" if high_closed else ")")
    return f"{left}, {right}"


def allowed_values(name: str, model: type[BaseModel] | None = None) -> str:
    """Human description of what parameter ``name`` of ``model`` (default
    :class:`DetectParams`) accepts."""
    field = (model or DetectParams).model_fields[name]
    ann = field.annotation
    choices = getattr(ann, "__args__", None)
    if choices and all(isinstance(c, str) for c in choices):
        return "one of " + ", ".join(repr(c) for c in choices)
    if ann is bool:  # pydantic's lax mode also takes 0/1 and "true"/"false"
        return "a boolean (true or false)"
    kind = "an integer" if ann is int else "a number"
    rng = _describe_range(field.metadata)
    return f"{kind} in {rng}" if rng else kind


def _message(err: dict[str, Any], model: type[BaseModel]) -> tuple[str, str | None]:
    loc = err.get("loc") or ()
    name = str(loc[0]) if loc else None
    got = err.get("input")
    if err["type"] == "extra_forbidden":
        allowed = ", ".join(model.model_fields)
        return f"Unknown parameter {name!r}. Allowed parameters: {allowed}.", name
    if name is None or name not in model.model_fields:
        # Raised by a model-level validator; its text already follows the template.
        msg = str(err.get("msg", "invalid parameters"))
        msg = msg.removeprefix("Value error, ")
        for field in model.model_fields:
            if f"'{field}'" in msg:
                return msg, field
        return msg, None
    if isinstance(got, float) and not math.isfinite(got):
        got = str(got)
    return f"The {name!r} parameter must be {allowed_values(name, model)}. Got {got!r} instead.", name


def parse_params(data: dict[str, Any] | DetectParams | None = None, **overrides: Any) -> DetectParams:
    """Validate user parameters, raising :class:`ParameterError` with one clear message.

    Parameters
    ----------
    data : dict or DetectParams, optional
        Parameters by name; missing ones come from the preset.
    **overrides
        Further parameters, taking precedence over ``data``.
    """
    return validate_model(DetectParams, data, **overrides)


def validate_model(model: type[M], data: dict[str, Any] | BaseModel | None = None, **overrides: Any) -> M:
    """Validate parameters against ``model`` (any featdet parameter model), raising
    :class:`ParameterError` with the one message template of this module.

    Parameters
    ----------
    model : type of pydantic BaseModel
        :class:`DetectParams` or another parameter model (e.g. the reconstruction's).
    data : dict or model instance, optional
        Parameters by name; missing ones take the model's defaults.
    **overrides
        Further parameters, taking precedence over ``data``.
    """
    if isinstance(data, BaseModel):
        data = data.model_dump(exclude_unset=True)
    if data is not None and not isinstance(data, dict):
        raise ParameterError(
            f"Parameters must be a JSON object of name: value. Got {type(data).__name__} instead."
        )
    merged = {**(data or {}), **overrides}
    for key, value in merged.items():
        if not isinstance(key, str):
            raise ParameterError(f"Parameter names must be strings. Got {key!r} instead.")
        # pydantic accepts nan/inf for floats and bools for numbers; we do not.
        if isinstance(value, bool) and key in model.model_fields and model.model_fields[key].annotation is not bool:
            raise ParameterError(
                f"The {key!r} parameter must be {allowed_values(key, model)}. Got {value!r} instead.", key
            )
        if isinstance(value, float) and not math.isfinite(value):
            raise ParameterError(
                f"The {key!r} parameter must be a finite number. Got {value!r} instead.", key
            )
    try:
        return model(**merged)
    except ValidationError as exc:
        message, name = _message(exc.errors()[0], model)
        raise ParameterError(message, name) from None
