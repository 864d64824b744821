"""Training-data exporters. Segmentation: YOLO-seg / COCO (`export_seg`); masks.py holds the mask <->
RLE / polygon conversions they share with the annotation page."""

from obeyed_core.export.seg import ExportReport, SplitReport, export_seg, split_episodes

__all__ = ["ExportReport", "SplitReport", "export_seg", "split_episodes"]
