"""``vusnet-augment``: preview VUS editing as a PNG grid (conf/augment_preview.yaml).

Each row: a source image, its edit, and the edit with its labels drawn over it (instance masks orange, part
masks blue, the set state items as text), like the paper's figure of edited results.

    vusnet-augment                                         # 6 scenes, settings of conf/augment/vus.yaml
    vusnet-augment augment.edit.warp=forward_knn preview.num=3 preview.out=/tmp/p.png
    vusnet-augment augment=vus_vhi                         # with VHI people (green: mask, skeleton, label)
"""

from __future__ import annotations

import logging
from pathlib import Path

import cv2
import hydra
import numpy as np
from omegaconf import DictConfig, OmegaConf

from vusnet.paths import CONF_DIR

log = logging.getLogger(__name__)

ORANGE = np.array([255, 140, 0], np.float32)
BLUE = np.array([30, 110, 255], np.float32)
GREEN = np.array([40, 220, 80], np.float32)
#: COCO-17 skeleton (keypoint index pairs) drawn over people.
COCO_SKELETON = (
    (15, 13),
    (13, 11),
    (16, 14),
    (14, 12),
    (11, 12),
    (5, 11),
    (6, 12),
    (5, 6),
    (5, 7),
    (6, 8),
    (7, 9),
    (8, 10),
    (1, 2),
    (0, 1),
    (0, 2),
    (1, 3),
    (2, 4),
    (3, 5),
    (4, 6),
)


def draw_people(out: np.ndarray, people) -> np.ndarray:
    """Overlay VHI people in place: mask green, box, COCO skeleton (visible keypoints green, hidden by a car
    orange) and the interaction label (``augment.human.synth.PersonLabel``)."""
    for p in people:
        m = p.mask
        out[m] = (0.6 * out[m] + 0.4 * GREEN).astype(out.dtype)
    for p in people:
        x, y, w, h = (int(v) for v in p.bbox)
        cv2.rectangle(out, (x, y), (x + w - 1, y + h - 1), (40, 220, 80), 1)
        kp = p.keypoints
        for a, b in COCO_SKELETON:
            if kp[a, 2] > 0 and kp[b, 2] > 0:
                cv2.line(
                    out,
                    (int(round(kp[a, 0])), int(round(kp[a, 1]))),
                    (int(round(kp[b, 0])), int(round(kp[b, 1]))),
                    (255, 255, 255),
                    1,
                    cv2.LINE_AA,
                )
        for kx, ky, kv in kp:
            if kv > 0:
                cv2.circle(out, (int(round(kx)), int(round(ky))), 2, (40, 220, 80) if kv == 2 else (255, 140, 0), -1)
        text = f"{p.label} ({p.part})"
        cv2.putText(out, text, (x, y + h + 14), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 3, cv2.LINE_AA)
        cv2.putText(out, text, (x, y + h + 14), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1, cv2.LINE_AA)
    return out


def draw_labels(image: np.ndarray, labels, people=()) -> np.ndarray:
    """Overlay instance masks (orange, edited cars only), part masks (blue), state text and the VHI people
    (:func:`draw_people`) on a copy."""
    from augment.vocab import STATE_ITEMS

    out = image.astype(np.float32)
    for lab in labels:
        if lab.category != 2:
            continue
        m = lab.mask & ~lab.part_mask
        out[m] = 0.6 * out[m] + 0.4 * ORANGE
        out[lab.part_mask] = 0.55 * out[lab.part_mask] + 0.45 * BLUE
    out = np.clip(out, 0, 255).astype(np.uint8)
    draw_people(out, people)
    for lab in labels:
        if lab.category != 2:
            continue
        contours, _ = cv2.findContours(lab.mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        cv2.drawContours(out, contours, -1, (255, 140, 0), 1)
        x, y, w, h = (int(v) for v in lab.bbox)
        cv2.rectangle(out, (x, y), (x + w - 1, y + h - 1), (255, 200, 0), 1)
        text = ", ".join(STATE_ITEMS[i] for i in np.flatnonzero(lab.states))
        cv2.putText(out, text, (x, max(12, y - 4)), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 3, cv2.LINE_AA)
        cv2.putText(out, text, (x, max(12, y - 4)), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1, cv2.LINE_AA)
    return out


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
    from vusnet.bench.augment import build_scene, load_real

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
    cv2.imwrite(str(out), cv2.cvtColor(grid, cv2.COLOR_RGB2BGR))
    log.info("wrote %s", out)
    print(f"wrote {out}")
    return out


@hydra.main(config_path=str(CONF_DIR), config_name="augment_preview", version_base="1.3")
def main(cfg: DictConfig) -> None:
    preview(cfg)


if __name__ == "__main__":
    main()
