"""The built-in synthetic world: an ApolloCar3D-format dataset of procedural cars on procedural streets,
with a VUS-format test split whose uncommon states are real 3D renders (parts opened, lights on).

Python API: :func:`build_world` (``out_dir, **settings``), :func:`ensure_world` (cached by a hash of the
settings under ``outputs/cache/synth``), :func:`load_pairs` / :func:`load_pair`, :class:`WorldSettings`.
CLI: ``vusnet-synth out=DIR num_images=N num_test_images=M seed=S resolution=W,H`` (``conf/synth.yaml``).

Output layout (``<out>/``)::

    car_models_json/<model>.json   ApolloCar3D model JSON (1-based faces, car_type 2x|3x|SUV)
    car_models.csv                 id,name,category of this tree's models (read by ApolloCar3DTree)
    parts/<model>.json             vusnet-parts/1 annotation (6 movable parts with hinges + 4 lights)
    images/<id>.jpg                train/val images, all cars in the common state
    car_poses/<id>.json            [{car_id, pose, area (visible px), visible_rate}]
    split/train.txt, split/val.txt image file names (the last val_fraction of the images is val)
    test/images/<id>.jpg           test images: a fraction ``uncommon_fraction`` of the cars in uncommon
    test/car_poses/<id>.json       states, rendered in 3D (ApolloCar3DTree(out, split="all", subdir="test"))
    test/split/test.txt
    vus_test.json                  VUS-format COCO over test/ (file_name relative to <out>): per car with
                                   >= min_area visible pixels: category 1|2, bbox (xywh of the mask), RLE
                                   segmentation (visible silhouette), area, iscrowd 0, segmentation_part (RLE
                                   of the visible pixels of parts in a non-default state, [] if none), states
                                   (12 ints), car_id, pose, car_index (position in car_poses), and
                                   opened_parts {part: angle_deg}, lights [lit state items]; with
                                   people_fraction > 0 also persons (category 3) interacting with truly
                                   opened parts: bbox, RLE segmentation, keypoints (17 x 3 COCO, v = 1
                                   behind a car), interaction {vehicle: car annotation id, part, label};
                                   with bystander_fraction > 0 also bystanders, persons beside cars with
                                   bbox, segmentation and keypoints and no interaction
    world.json                     the settings the world was built with
    paired/<pair_id>/              only with paired=true, one folder per pair:
        closed.png                 the scene with every part closed (PNG, lossless, for PSNR/SSIM)
        opened.png                 the same scene, lighting and sensor noise with one part of one car opened
        instance_closed.png        that car's visible silhouette in closed.png (0/255)
        instance_opened.png        ... in opened.png
        part_mask.png              visible pixels of the opened part in opened.png
        lit.png                    opened.png with one light state of that car on (when it has lamps)
        lamp_mask.png              visible front faces of the lit lamps in lit.png
        opening.json               {pair_id, image_size, K, car_index, car_id, model, pose (6), part,
                                    state_item, angle_deg, angle_rad, hinge {origin, direction} (model
                                    frame), sun_direction, sun_irradiance (camera frame), cars [{car_id, pose}],
                                    light (the light state of lit.png, or null)}

Model frame, parts and materials: ``cars.py``; pose sampling fitted to real poses: ``poses.py``; rendering:
``render.py``; scene sampling: ``scene.py``; writing: ``world.py``; preview sheet: ``preview.py``.
Image ``i`` of a split is drawn from ``np.random.default_rng(SeedSequence([seed, split, i]))``, so worlds are
byte-identical for the same settings whatever the number of worker processes.
"""

from datamodules.synthetic.world import PairedSample, WorldSettings, build_world, ensure_world, load_pair, load_pairs

__all__ = ["PairedSample", "WorldSettings", "build_world", "ensure_world", "load_pair", "load_pairs"]
