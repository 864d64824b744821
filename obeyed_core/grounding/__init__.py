"""Object-centric grounding: which proposals are the task objects, in the base view and then the wrist view."""

from obeyed_core.grounding.geometric import GeometricMatchConfig, match_geometric, project_mask
from obeyed_core.grounding.spatial import resolve_spatial, spatial_word

__all__ = ["GeometricMatchConfig", "match_geometric", "project_mask", "resolve_spatial", "spatial_word"]
