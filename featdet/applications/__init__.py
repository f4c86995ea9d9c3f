"""The paper's downstream applications (Section 5): segmentation and feature lines."""

from .feature_lines import FeatureLines, extract_feature_lines, write_polylines_obj
from .segmentation import segment

__all__ = ["FeatureLines", "extract_feature_lines", "segment", "write_polylines_obj"]
