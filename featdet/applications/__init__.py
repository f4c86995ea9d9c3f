"""The paper's downstream applications (Section 5): segmentation, feature lines and
surface reconstruction."""

from .feature_lines import FeatureLines, extract_feature_lines, write_polylines_obj
from .reconstruct import (Reconstruction, ReconstructionError, ReconstructParams, SolverMissingError,
                          parse_reconstruct_params, reconstruct, write_mesh)
from .segmentation import segment

__all__ = ["FeatureLines", "Reconstruction", "ReconstructionError", "ReconstructParams", "SolverMissingError",
           "extract_feature_lines", "parse_reconstruct_params", "reconstruct", "segment", "write_mesh",
           "write_polylines_obj"]
