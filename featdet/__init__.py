"""featdet: robust and accurate feature detection on point clouds.

The method of "Robust and Accurate Feature Detection on Point Clouds" (CAD 2023),
read as in docs/method.md. Public API::

    from featdet import detect, read_cloud, parse_params
    cloud = read_cloud("part.ply")
    result = detect(cloud, {"radius": 6})
    result.labels  # 0 non-feature, 1 feature, 2 boundary

    stats = cloud_stats(cloud)          # spacing and noise of the whole cloud,
    part = detect(cloud.points[:5000], None, stats)  # used for a part of it

The names are imported on first use (PEP 562), so ``import featdet.cli`` loads
neither NumPy nor the detector: the command line sets its process-wide thread
settings (:mod:`featdet._process`) before NumPy's BLAS starts its threads.
"""

from __future__ import annotations

import importlib

__version__ = "0.1.0"

#: Public name -> the submodule defining it.
_EXPORTS = {
    "PointCloud": ".cloud",
    "CloudStats": ".detector", "cloud_stats": ".detector", "detect": ".detector",
    "CloudFormatError": ".errors", "CloudTooSmallError": ".errors", "FeatdetError": ".errors",
    "ParameterError": ".errors",
    "score": ".metrics", "truth_from_cloud": ".metrics",
    "DetectParams": ".params", "parse_params": ".params",
    "BOUNDARY": ".result", "FEATURE": ".result", "NON_FEATURE": ".result", "Detection": ".result",
    "read_cloud": ".io", "write_cloud_ply": ".io", "write_result": ".io", "write_result_ply": ".io",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(module, __name__), name)
    globals()[name] = value  # later look-ups skip this function
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
