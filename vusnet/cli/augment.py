"""``vusnet-augment``: preview VUS editing as a PNG grid (conf/augment_preview.yaml).

Each row: a source image, its edit, and the edit with its labels drawn over it by ``augment.overlay``
(edited cars red, part masks blue, the set state items as text), like the paper's figure of edited results.

    vusnet-augment                                         # 6 scenes, settings of conf/augment/vus.yaml
    vusnet-augment augment.edit.warp=forward_knn preview.num=3 preview.out=/tmp/p.png
    vusnet-augment augment=vus_vhi                         # with VHI people (pink: mask, skeleton, label)
"""

from __future__ import annotations

import logging
from pathlib import Path

import cv2
import hydra
import numpy as np
from omegaconf import DictConfig, OmegaConf

from augment.io import write_image
from vusnet.paths import CONF_DIR

log = logging.getLogger(__name__)


def draw_labels(image: np.ndarray, labels, people=()) -> np.ndarray:
    """The edited cars (``augment.edit.labels.EditLabel`` of category car_uncommon: mask, part mask, state
    text) and the VHI people (``augment.human.synth.PersonLabel``: mask, skeleton, interaction) drawn on a
    copy of ``image`` by :func:`augment.overlay.draw_instances`."""
    from augment.overlay import draw_instances, xywh_to_xyxy
    from augment.vocab import CATEGORY_CAR_UNCOMMON, CATEGORY_PERSON, NUM_STATES

    cars = [lab for lab in labels if lab.category == CATEGORY_CAR_UNCOMMON]
    people = list(people)
    n = len(cars) + len(people)
    no_states = np.zeros(NUM_STATES, np.float32)
    empty = np.zeros(image.shape[:2], bool)
    return draw_instances(
        image,
        xywh_to_xyxy([lab.bbox for lab in cars] + [p.bbox for p in people]),
        [CATEGORY_CAR_UNCOMMON] * len(cars) + [CATEGORY_PERSON] * len(people),
        masks=[lab.mask for lab in cars] + [p.mask for p in people],
        part_masks=[lab.part_mask for lab in cars] + [empty] * len(people),
        states=np.array([lab.states for lab in cars] + [no_states] * len(people)).reshape(n, NUM_STATES),
        keypoints=[None] * len(cars) + [p.keypoints for p in people],
        captions=[""] * len(cars) + ["bystander" if p.label is None else f"{p.label} ({p.part})" for p in people],
    )


def _zoom_box(labels, shape, margin=0.35, people=()):
    boxes = [lab.bbox for lab in labels if lab.category == 2] + [p.bbox for p in people]
    if not boxes:
        return 0, 0, shape[1], shape[0]
    x0 = min(b[0] for b in boxes)
    y0 = min(b[1] for b in boxes)
    x1 = max(b[0] + b[2] for b in boxes)
    y1 = max(b[1] + b[3] for b in boxes)
    w, h = x1 - x0, y1 - y0
    side = max(w, h * 1.6) * (1 + 2 * margin) + 40  # keep a wide aspect, room for the state text
    cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
    bw, bh = side, side / 1.6
    X0 = int(np.clip(cx - bw / 2, 0, max(0, shape[1] - bw)))
    Y0 = int(np.clip(cy - bh / 2, 0, max(0, shape[0] - bh)))
    return X0, Y0, int(min(shape[1], X0 + bw)), int(min(shape[0], Y0 + bh))


def preview(cfg: DictConfig) -> Path:
    from augment.edit import EditConfig, edit_scene
    from datamodules.shaded_scenes import build_scene, load_real

    p = cfg.preview
    edit_cfg = cfg.augment.edit
    config = None
    if edit_cfg is not None:
        d = OmegaConf.to_container(edit_cfg, resolve=True)
        d["p_edit"] = float(p.p_edit)
        if p.get("p_human") is not None:
            d["p_human"] = float(p.p_human)
        config = EditConfig.from_dict(d)
    if p.source != "real":
        raise SystemExit(f"preview.source: {p.source!r} is not available (expected 'real')")
    models, poses = load_real(Path(p.models_dir), p.parts_dir, Path(p.poses_dir))
    width = int(p.width)
    size = (width, int(round(width * 2710 / 3384)))
    rng = np.random.default_rng(int(cfg.seed))
    rows = []
    picked = rng.permutation(len(poses))
    for k in picked:
        if len(rows) >= int(p.num):
            break
        scene = build_scene(models, poses[k], size)
        res = edit_scene(
            scene, np.random.default_rng([int(cfg.seed), int(k)]), config, edits=[] if config is None else None
        )
        if config is not None and (not res.edits or (config.p_human > 0 and not res.people)):
            continue  # show edits, and with people asked for (augment=vus_vhi) scenes that got people
        cells = [scene.image, res.image, draw_labels(res.image, res.labels, res.people)]
        if p.zoom:
            x0, y0, x1, y1 = _zoom_box(res.labels, scene.image.shape, people=res.people)
            cells = [c[y0:y1, x0:x1] for c in cells]
        cw = int(p.cell_width)
        ch = int(round(cells[0].shape[0] * cw / cells[0].shape[1]))
        cells = [
            cv2.resize(x, (cw, ch), interpolation=cv2.INTER_AREA if x.shape[1] > cw else cv2.INTER_LINEAR)
            for x in cells
        ]
        sep = np.full((ch, 6, 3), 255, np.uint8)
        row = np.concatenate([cells[0], sep, cells[1], sep, cells[2]], axis=1)
        rows.append(row)
        log.info(
            "scene %d: edits %s, people %s, stats %s",
            k,
            [(e.car_index, [m.part for m in e.motions], e.light_items) for e in res.edits],
            [(q.car_index, q.part, q.label) for q in res.people],
            dict(res.stats),
        )
    if not rows:
        raise SystemExit("no scene had an editable car (see the sampler's skip reasons in the log)")
    width = max(r.shape[1] for r in rows)
    rows = [np.pad(r, ((0, 6), (0, width - r.shape[1]), (0, 0)), constant_values=255) for r in rows]
    grid = np.concatenate(rows, axis=0)
    out = Path(p.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    write_image(out, grid)
    log.info("wrote %s", out)
    print(f"wrote {out}")
    return out


@hydra.main(config_path=str(CONF_DIR), config_name="augment_preview", version_base="1.3")
def main(cfg: DictConfig) -> None:
    preview(cfg)


if __name__ == "__main__":
    main()
