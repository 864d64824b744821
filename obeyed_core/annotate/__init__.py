"""Mask corrections for recorded episodes: storage beside the episode, and propagation to later frames.

    store = AnnotationStore("episodes/ep0.mcap")
    ann = frame_annotation(reader, store, "base", 12)        # corrected masks, else the recorded ones
    store.save("base", 12, ann.instances, base_revision=ann.revision, width=ann.width, height=ann.height)
    propagate("episodes/ep0.mcap", "base", 12, n=10)          # unreviewed suggestions for frames 13..22
"""

from obeyed_core.annotate.propagate import PROPAGATED, PropagationResult, propagate, track_instances
from obeyed_core.annotate.store import (
    AnnotationStore,
    ConflictError,
    FrameAnnotation,
    FrameRecord,
    FrameStatus,
    Instance,
    annotations_dir,
    frame_annotation,
    recorded_instances,
)

__all__ = [
    "PROPAGATED",
    "AnnotationStore",
    "ConflictError",
    "FrameAnnotation",
    "FrameRecord",
    "FrameStatus",
    "Instance",
    "PropagationResult",
    "annotations_dir",
    "frame_annotation",
    "propagate",
    "recorded_instances",
    "track_instances",
]
