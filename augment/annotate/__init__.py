"""Automatic 3D part annotation of car CAD models (``vusnet-parts/1``): frame, parts, hinges, checks, sheet.

Entry points: :func:`annotate_mesh` (one model -> :class:`augment.parts.PartAnnotation`),
:func:`check_annotation` (the checks with their figures), :func:`annotate_checked` (both, as every batch
of models uses them), :func:`render_sheet` (contact sheet).
"""

from augment.annotate.batch import Outcome, annotate_checked
from augment.annotate.checks import CheckResult, check_annotation
from augment.annotate.frame import CarFrame, FrameError, estimate_frame
from augment.annotate.segment import annotate_mesh
from augment.annotate.sheet import render_sheet

__all__ = [
    "CarFrame",
    "CheckResult",
    "FrameError",
    "Outcome",
    "annotate_checked",
    "annotate_mesh",
    "check_annotation",
    "estimate_frame",
    "render_sheet",
]
