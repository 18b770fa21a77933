"""Annotate one model and check it: the single step every batch of models goes through.

``vusnet-parts annotate``, the automatic annotations of the preview and the benchmarks all use
:func:`annotate_checked`, so a model the method cannot handle (no frame found, or failing its checks) is
treated the same everywhere: it gets no annotation, and the reason is kept.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from augment.annotate.checks import CheckResult, check_annotation
from augment.annotate.frame import FrameError
from augment.annotate.segment import annotate_mesh
from augment.parts import PartAnnotation

#: Changes whenever the annotator's output changes; caches of automatic annotations key on it.
ANNOTATOR_VERSION = 3


@dataclass
class Outcome:
    """What annotating one model gave.

    Attributes:
        model: model name. annotation: the annotation with its ``checks`` record (also when it failed
        them), ``None`` when no frame was found. info: the annotator's diagnostics. result: the checks.
        reason: why the model failed (``None`` when it passed). seconds: annotation time.
    """

    model: str
    annotation: PartAnnotation | None
    info: dict = field(default_factory=dict)
    result: CheckResult | None = None
    reason: str | None = None
    seconds: float = 0.0

    @property
    def ok(self) -> bool:
        return self.reason is None


def annotate_checked(
    vertices: np.ndarray,
    faces: np.ndarray,
    model: str,
    car_type: str = "",
    seed: int = 0,
    correct: Callable[[PartAnnotation], PartAnnotation] | None = None,
) -> Outcome:
    """Annotate ``(V, 3)`` model-frame ``vertices`` / ``(F, 3)`` 0-based ``faces``, apply ``correct`` (a
    person's override) if given, and run every check. A :class:`FrameError` becomes the reason."""
    t0 = time.perf_counter()
    try:
        ann, info = annotate_mesh(vertices, faces, model, car_type, seed=seed)
    except FrameError as e:
        return Outcome(model, None, reason=f"no frame: {e}", seconds=time.perf_counter() - t0)
    seconds = time.perf_counter() - t0
    if correct is not None:
        ann = correct(ann)
    result = check_annotation(ann, vertices, faces)
    ann.checks = result.as_record()
    reason = None if result.ok else "failed checks: " + "; ".join(result.problems)
    return Outcome(model, ann, info, result, reason, seconds)
