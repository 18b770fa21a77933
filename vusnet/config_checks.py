"""Range checks of configuration values, run when an entry point starts (before data or workers exist).

A value out of range (``augment.edit.p_edit=2.0``, ``num_images=-1``, ``resolution=0,0``) is refused at
once with :class:`ConfigError` naming the key, the expected range and the value given, instead of
passing silently or failing late deep inside a worker. Keys absent from a configuration are not checked.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable

from omegaconf import DictConfig, OmegaConf

_ABSENT = object()


class ConfigError(ValueError):
    """A configuration value is out of range; the message names the key."""


def _number(v) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


def _int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def probability(v) -> str | None:
    return None if _number(v) and 0.0 <= v <= 1.0 else "a probability in [0, 1]"


def non_negative_int(v) -> str | None:
    return None if _int(v) and v >= 0 else "an integer >= 0"


def positive_int(v) -> str | None:
    return None if _int(v) and v >= 1 else "an integer >= 1"


def non_negative(v) -> str | None:
    return None if _number(v) and v >= 0 else "a finite number >= 0"


def steps_or_unlimited(v) -> str | None:
    return None if v is None or (_int(v) and (v >= 1 or v == -1)) else "an integer >= 1, or -1 (no limit)"


def size_pair(v) -> str | None:
    ok = isinstance(v, list | tuple) and len(v) == 2 and all(_int(x) and x >= 1 for x in v)
    return None if ok else "[width, height], two integers >= 1 (pixels)"


def optional_size_pair(v) -> str | None:
    return None if v is None else size_pair(v)


def ordered_fraction_pair(v) -> str | None:
    ok = isinstance(v, list | tuple) and len(v) == 2 and all(_number(x) for x in v) and 0 <= v[0] <= v[1] <= 1
    return None if ok else "[lo, hi] with 0 <= lo <= hi <= 1"


def ordered_count_pair(v) -> str | None:
    ok = isinstance(v, list | tuple) and len(v) == 2 and all(_int(x) for x in v) and 0 <= v[0] <= v[1]
    return None if ok else "[lo, hi] integers with 0 <= lo <= hi"


def one_of(*choices) -> Callable[[object], str | None]:
    def check(v) -> str | None:
        return None if v in choices else "one of " + ", ".join(repr(c) for c in choices)

    return check


Check = tuple[str, Callable[[object], str | None]]

_EDIT: list[Check] = [
    (f"augment.edit.{k}", probability)
    for k in ("p_edit", "p_movable", "p_lights", "p_human", "p_bystander", "min_visible_fraction", "max_truncation")
] + [
    ("augment.edit.max_bystanders", non_negative_int),
    ("augment.edit.min_visible_rate", probability),
    ("augment.edit.angle_fraction", ordered_fraction_pair),
    ("augment.edit.max_edits", non_negative_int),
    ("augment.edit.max_parts", positive_int),
    ("augment.edit.min_area", non_negative),
    ("augment.edit.min_part_pixels", non_negative),
    ("augment.edit.min_lamp_pixels", non_negative),
]


def _world(prefix: str) -> list[Check]:
    return [
        (f"{prefix}num_images", non_negative_int),
        (f"{prefix}num_test_images", non_negative_int),
        (f"{prefix}resolution", size_pair),
        (f"{prefix}val_fraction", probability),
        (f"{prefix}uncommon_fraction", probability),
        (f"{prefix}people_fraction", probability),
        (f"{prefix}bystander_fraction", probability),
        (f"{prefix}max_bystanders", non_negative_int),
        (f"{prefix}cars_per_image", ordered_count_pair),
        (f"{prefix}num_models", positive_int),
        (f"{prefix}min_area", non_negative),
        (f"{prefix}jpeg_quality", lambda v: None if _int(v) and 1 <= v <= 100 else "an integer in 1..100"),
        (f"{prefix}workers", positive_int),
        (f"{prefix}num_pairs", lambda v: None if v is None else non_negative_int(v)),
    ]


TRAIN_CHECKS: list[Check] = [
    ("seed", lambda v: None if _int(v) else "an integer"),
    ("data.image_size", optional_size_pair),
    ("data.batch_size", positive_int),
    ("data.eval_batch_size", positive_int),
    ("data.num_workers", non_negative_int),
    ("trainer.max_epochs", steps_or_unlimited),
    ("trainer.max_steps", steps_or_unlimited),
    # vusnet.models.precision.MIXED_PRECISION_MODES (not imported: this module stays free of torch)
    ("model.model.mixed_precision", one_of("off", "bf16", "auto")),
    *_EDIT,
    *_world("data.world."),
    *_world("data.val_world."),
]
EVAL_CHECKS: list[Check] = [("split", one_of("val", "test", "train_edits")), *TRAIN_CHECKS]
SYNTH_CHECKS: list[Check] = [("seed", lambda v: None if _int(v) else "an integer"), *_world("")]
PREDICT_CHECKS: list[Check] = [("score_thresh", probability), ("image_size", optional_size_pair)]


def check_config(cfg: DictConfig, checks: Iterable[Check]) -> None:
    """Raise :class:`ConfigError` for the first key of ``checks`` whose value is out of range."""
    for key, check in checks:
        try:
            value = OmegaConf.select(cfg, key, default=_ABSENT, throw_on_missing=False)
        except Exception as e:  # noqa: BLE001 - an interpolation that cannot resolve
            raise ConfigError(f"config key {key!r}: cannot be resolved ({e})") from None
        if value is _ABSENT or value == "???":  # absent, or mandatory and not given (Hydra says so itself)
            continue
        if OmegaConf.is_config(value):
            value = OmegaConf.to_container(value, resolve=True)
        expected = check(value)
        if expected is not None:
            raise ConfigError(f"config key {key!r}: expected {expected}, got {value!r}")


def check_train_config(cfg: DictConfig) -> None:
    check_config(cfg, TRAIN_CHECKS)
