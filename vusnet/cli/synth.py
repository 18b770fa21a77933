"""``vusnet-synth``: build the built-in synthetic ApolloCar3D-format world (Hydra app, ``conf/synth.yaml``).

    vusnet-synth out=DIR num_images=N num_test_images=M seed=S resolution=W,H \
                 [models_dir=... parts_dir=... poses_dir=... backgrounds_dir=... paired=true]

The layout written is documented in ``datamodules/synthetic/__init__.py``. Same settings -> byte-identical
output. ``resolution=W,H`` is accepted as written (Hydra would read a bare comma list as a sweep).
An interrupted build leaves ``out`` marked as a partial world; a rerun says so and replaces it (or a
complete world) with ``overwrite=true``. Values out of range are refused at start naming the key.
"""

from __future__ import annotations

import re
import sys
import time
from pathlib import Path

import hydra
from omegaconf import DictConfig, OmegaConf

from vusnet.paths import CONF_DIR

_PAIR_KEYS = ("resolution", "cars_per_image")


def _rewrite_pairs(argv: list[str]) -> list[str]:
    """``resolution=846,677`` -> ``resolution=[846,677]`` (and the same for cars_per_image)."""
    out = []
    for a in argv:
        m = re.fullmatch(rf"(\+*)({'|'.join(_PAIR_KEYS)})=(\d+)[,x](\d+)", a)
        out.append(f"{m.group(1)}{m.group(2)}=[{m.group(3)},{m.group(4)}]" if m else a)
    return out


@hydra.main(config_path=str(CONF_DIR), config_name="synth", version_base="1.3")
def run(cfg: DictConfig) -> str:
    from datamodules.synthetic import WorldSettings, build_world
    from datamodules.synthetic.preview import preview_sheet
    from datamodules.synthetic.world import PARTIAL_MARKER, WorldExistsError
    from vusnet.config_checks import SYNTH_CHECKS, check_config

    check_config(cfg, SYNTH_CHECKS)
    d = OmegaConf.to_container(cfg, resolve=True)
    out = d.pop("out")
    want_preview = d.pop("preview")
    n_preview = d.pop("preview_images")
    progress = d.pop("progress")
    overwrite = bool(d.pop("overwrite", False))
    settings = WorldSettings.from_dict(d)
    t0 = time.perf_counter()
    try:
        root = build_world(out, progress=progress, overwrite=overwrite, **vars(settings))
    except WorldExistsError as e:
        raise SystemExit(f"out={e}") from None
    except BaseException:
        if (Path(out) / PARTIAL_MARKER).is_file():
            print(f"\nincomplete world left in {out} (marked {PARTIAL_MARKER}); rerun with overwrite=true", flush=True)
        raise
    dt = time.perf_counter() - t0
    print(
        f"synthetic world: {settings.num_images} train/val + {settings.num_test_images} test images at "
        f"{settings.resolution[0]}x{settings.resolution[1]} in {dt:.1f} s -> {root}"
    )
    if want_preview and settings.num_test_images > 0:
        print(f"preview: {preview_sheet(root, root / 'preview.png', num=n_preview)}")
    return str(root)


def main(argv: list[str] | None = None) -> None:
    from vusnet.signals import handled

    if argv is not None:
        sys.argv = [sys.argv[0]] + list(argv)
    sys.argv = [sys.argv[0]] + _rewrite_pairs(sys.argv[1:])
    with handled():  # SIGTERM/SIGINT stop the workers and leave the partial-world marker
        run()


if __name__ == "__main__":
    main()
