"""featdet: robust and accurate feature detection on point clouds.

The method of "Robust and Accurate Feature Detection on Point Clouds" (CAD 2023),
read as in docs/method.md. Public API::

    from featdet import detect, read_cloud, parse_params
    cloud = read_cloud("part.ply")
    result = detect(cloud, {"radius": 6})
    result.labels  # 0 non-feature, 1 feature, 2 boundary

    stats = cloud_stats(cloud)          # spacing and noise of the whole cloud,
    part = detect(cloud.points[:5000], None, stats)  # used for a part of it
"""

from .cloud import PointCloud
from .detector import CloudStats, cloud_stats, detect
from .errors import CloudFormatError, CloudTooSmallError, FeatdetError, ParameterError
from .metrics import score, truth_from_cloud
from .params import DetectParams, parse_params
from .result import BOUNDARY, FEATURE, NON_FEATURE, Detection

from .io import read_cloud, write_cloud_ply, write_result, write_result_ply

__version__ = "0.1.0"

__all__ = [
    "BOUNDARY", "FEATURE", "NON_FEATURE", "CloudFormatError", "CloudStats", "CloudTooSmallError",
    "DetectParams", "Detection", "FeatdetError", "ParameterError", "PointCloud",
    "cloud_stats", "detect", "parse_params", "read_cloud", "score", "truth_from_cloud", "write_cloud_ply", "write_result",
    "write_result_ply",
]
