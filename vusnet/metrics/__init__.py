"""Evaluation of the VUS network: COCO mAP (bbox, segm, part), state match rate, maximum IoU."""

from vusnet.metrics.coco import BACKENDS, coco_evaluate
from vusnet.metrics.evaluator import VUSEvaluator, greedy_match

__all__ = ["BACKENDS", "VUSEvaluator", "coco_evaluate", "greedy_match"]
