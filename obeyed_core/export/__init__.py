"""Training-data exporters. Segmentation: YOLO-seg / COCO (`export_seg`); the mask <-> RLE / polygon
conversions they share with the annotation store and page are in `obeyed_core.masks`."""

from obeyed_core.export.seg import ExportReport, SplitReport, export_seg, split_episodes

__all__ = ["ExportReport", "SplitReport", "export_seg", "split_episodes"]
