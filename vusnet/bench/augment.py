"""``vusnet-bench augment``: speed of VUS editing per edited vehicle, by stage, and its fidelity.

Speed: real ApolloCar3D car models posed with real car_poses files (Camera_5 K scaled to the resolution),
every car of a pose file present, the cars that pass the sampler's filters edited (one or two movable parts
plus a light event). Source images are shaded renders of those cars over a plain background (real
ApolloCar3D images are not shipped). One core: numba and OpenCV limited to one thread.
Reported: median ms per edited vehicle of each stage (``augment.edit.STAGES``) and their total, at
ApolloCar3D half resolution (1692 x 1355) and at the training resolution (``train_width``).

Fidelity (``fidelity=true``): the edit against a ground truth of the same opening, over the part's region,
PSNR and SSIM (medians), ``forward_knn`` vs ``inverse`` and environment map on/off, plus the unedited
closed image as the do-nothing reference. Two sources (``fidelity_source``):

* ``synthetic`` (default): the synthetic world's paired mode (``datamodules.synthetic``, built once under
  ``outputs/cache/synth``; ``pairs`` pairs at ``fidelity_resolution``). Per pair the edit scene is rebuilt
  from the world's tree (closed image, K, every car with its model, parts and pose from ``opening.json``),
  the target car's part is opened by the same angle, and the result is compared with the opened render
  over the opened part's visible pixels (``part_mask.png``). ``world_models=real`` builds the world from
  ``models_dir``/``parts_dir``/``poses_dir`` (the real models) instead of its procedural ones.
  JSON: ``fidelity.<warp>.<envmap|no_envmap>.<psnr|ssim>`` (and ``.beats_unedited``: the fraction of pairs
  where the edit's PSNR beats the unedited image's), ``fidelity.unedited.<psnr|ssim>``, ``fidelity.count``
  (pairs measured), ``fidelity.pairs``, ``fidelity.skipped_small_region``. By region
  (``augment.edit.REGIONS``: what the edit wrote as the moved outer side, its reverse side, the revealed
  opening, lamps; a pair counts for a region with at least ``MIN_REGION_PIXELS`` of it):
  ``fidelity.<warp>.<envmap>.regions.<region>.{psnr,count}`` and ``.unedited_regions`` (the closed image
  over the same pixels). The lamps' region comes from a second edit of each pair with the pair's light
  state on as well (``opening.json`` ``light``), against ``lit.png``; the whole part and the other regions
  are those of the opening alone. ``relight=false`` turns off the outer side's relighting
  (``EditConfig.relight``), ``grain=false`` the sensor grain of the synthesised pixels
  (``EditConfig.grain``), ``lamp_emission=X`` lights the lamps with that emission (default: the middle
  of ``EditConfig.lamp_emission``, which training draws from). Per region also the noise level
  (``.regions.<region>.noise``, sRGB levels: the MAD of a high-pass residual, as ``augment.edit.grain``
  measures it) of the edit and of the truth
  (``.truth_noise``) over the same pixels: an edit smoother than the truth shows its part by that alone.
* ``real``: real models posed by real pose files, rendered by :func:`render_shaded` closed and opened
  (stand-in renders); region: the opened part where it is the nearest surface. JSON: ``fidelity_real.*``.
* ``both``: the two, two tables.

Usage::

    vusnet-bench augment [repeat=3] [train_width=1333] [speed=true] [fidelity=false]
                         [fidelity_source=synthetic|real|both] [pairs=24] [fidelity_resolution=846x677]
                         [world_models=synthetic|real] [world=DIR] [models_dir=...] [parts_dir=DIR|auto]
                         [poses_dir=...] [relight=true] [grain=true] [lamp_emission=X]
                         [out=FILE]

``world=DIR``: an existing world built with ``paired=true`` (skips the build).
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import cv2
import numpy as np

from augment.edit import REGIONS
from augment.shading import LUMA
from datamodules.shaded_scenes import build_scene, load_real, render_shaded
from vusnet.bench.common import median, parse_kv, print_table, write_json
from vusnet.paths import PROJECT_ROOT, SHARED_DIR, cache_dir

FIXTURE_PARTS = PROJECT_ROOT / "tests" / "fixtures" / "parts"

# ----------------------------------------------------------------------------------------- speed


def _speed(models, pose_files, size, warp, repeat, seed=0):
    from augment.edit import STAGES, EditConfig, edit_scene

    cfg = EditConfig(p_edit=1.0, max_edits=8, warp=warp, p_lights=0.5, max_parts=2)
    per_vehicle = {s: [] for s in STAGES + ("total",)}
    n_edited = 0
    for cars in pose_files:
        scene = build_scene(models, cars, size)
        for r in range(repeat + 1):  # first pass warms caches and numba
            rng = np.random.default_rng(1000 + r)
            t0 = time.perf_counter()
            res = edit_scene(scene, rng, cfg)
            total = (time.perf_counter() - t0) * 1e3
            n = len(res.edits)
            if r == 0 or n == 0:
                continue
            for s in STAGES:
                per_vehicle[s].append(res.timings[s] / n)
            per_vehicle["total"].append(total / n)
            n_edited += n
    return {s: median(v) for s, v in per_vehicle.items()}, n_edited


# -------------------------------------------------------------------------------------- fidelity


def _psnr_ssim(a: np.ndarray, b: np.ndarray, mask: np.ndarray) -> tuple[float, float]:
    """PSNR (dB) and SSIM (Wang et al. 2004, 7x7 Gaussian window on luminance) over ``mask``."""
    a = a.astype(np.float64)
    b = b.astype(np.float64)
    mse = float(((a[mask] - b[mask]) ** 2).mean())
    psnr = 10 * np.log10(255.0**2 / max(mse, 1e-10))
    luma = LUMA.astype(np.float64)
    ya, yb = a @ luma, b @ luma

    def blur(x):
        return cv2.GaussianBlur(x, (7, 7), 1.5)

    mu_a, mu_b = blur(ya), blur(yb)
    saa = blur(ya * ya) - mu_a**2
    sbb = blur(yb * yb) - mu_b**2
    sab = blur(ya * yb) - mu_a * mu_b
    c1, c2 = (0.01 * 255) ** 2, (0.03 * 255) ** 2
    ssim = ((2 * mu_a * mu_b + c1) * (2 * sab + c2)) / ((mu_a**2 + mu_b**2 + c1) * (saa + sbb + c2))
    return float(psnr), float(ssim[mask].mean())


WARP_NAMES = ("forward_knn", "inverse")
ENVMAP_KEYS = ("envmap", "no_envmap")


#: A region counts in a pair when the edit wrote at least this many of its pixels.
MIN_REGION_PIXELS = 50


class _FidelityAccumulator:
    """Per-pair PSNR/SSIM of every (warp, envmap) edit and of the unedited closed image; medians.

    Besides the whole opened part, the PSNR is broken down by what the edit wrote
    (``augment.edit.REGIONS``: the moved outer side, its reverse side, the revealed opening, lamps),
    each against the unedited image over the same pixels.
    """

    def __init__(self, relight: bool = True, grain: bool = True, lamp_emission: float | None = None):
        self.relight = relight
        self.grain = grain
        self.lamp_emission = lamp_emission
        self.values = {(w, e): ([], []) for w in WARP_NAMES for e in ENVMAP_KEYS}
        self.unedited = ([], [])
        self.wins = {k: 0 for k in self.values}  # pairs where the edit's PSNR beats the unedited image's
        self.regions = {(w, e): {r: [] for r in REGIONS} for w in WARP_NAMES for e in ENVMAP_KEYS}
        self.unedited_regions = {(w, e): {r: [] for r in REGIONS} for w in WARP_NAMES for e in ENVMAP_KEYS}
        # noise level of the edit and of the truth per region: (edit, truth) pairs
        self.noise = {(w, e): {r: [] for r in REGIONS} for w in WARP_NAMES for e in ENVMAP_KEYS}
        self.count = 0

    def measure(
        self,
        scene,
        car_index: int,
        motion: tuple,
        truth: np.ndarray,
        region: np.ndarray,
        light: str | None = None,
        lit_truth: np.ndarray | None = None,
    ) -> None:
        """Edit ``scene`` with ``motion`` on car ``car_index`` in every variant; compare with ``truth``.

        ``light`` / ``lit_truth``: a light state of the car and the truth with it on as well; the same edit
        with the light event gives the lamps' region (the whole-part figures stay those of ``motion`` alone).
        """
        from augment.edit import CarEdit, EditConfig, edit_scene

        p0, s0 = _psnr_ssim(scene.image, truth, region)
        self.unedited[0].append(p0)
        self.unedited[1].append(s0)
        for w in WARP_NAMES:
            for e in ENVMAP_KEYS:
                cfg = EditConfig(
                    warp=w, envmap="image" if e == "envmap" else "none", relight=self.relight, grain=self.grain
                )
                res = edit_scene(
                    scene, np.random.default_rng(0), cfg, edits=[CarEdit(car_index, motion, ())], record_regions=True
                )
                if not res.edits:
                    raise RuntimeError(f"{scene.image_id or 'scene'}: edit of car {car_index} {motion} not applied")
                p, ss = _psnr_ssim(res.image, truth, region)
                self.values[(w, e)][0].append(p)
                self.values[(w, e)][1].append(ss)
                self.wins[(w, e)] += int(p > p0)
                for name, mask in res.regions.items():
                    if int(mask.sum()) >= MIN_REGION_PIXELS:
                        self.regions[(w, e)][name].append(_psnr(res.image, truth, mask))
                        self.unedited_regions[(w, e)][name].append(_psnr(scene.image, truth, mask))
                        noise = _noise_level(res.image, mask), _noise_level(truth, mask)
                        if not np.isnan(noise[0]):
                            self.noise[(w, e)][name].append(noise)
                if light is not None and lit_truth is not None:  # lamps keep the source's texture: no noise figure
                    lit = edit_scene(
                        scene,
                        np.random.default_rng(0),
                        cfg,
                        edits=[CarEdit(car_index, motion, (light,), lamp_emission=self.lamp_emission)],
                        record_regions=True,
                    )
                    lamps = lit.regions["lamps"] if lit.edits else None
                    if lamps is not None and int(lamps.sum()) >= MIN_REGION_PIXELS:
                        self.regions[(w, e)]["lamps"].append(_psnr(lit.image, lit_truth, lamps))
                        self.unedited_regions[(w, e)]["lamps"].append(_psnr(scene.image, lit_truth, lamps))
        self.count += 1

    def result(self) -> dict:
        def region_medians(values: dict[str, list], noise: dict[str, list] | None = None) -> dict:
            out = {r: {"psnr": median(v) if v else float("nan"), "count": len(v)} for r, v in values.items()}
            for r, pairs in (noise or {}).items():
                out[r]["noise"] = median([a for a, _ in pairs]) if pairs else float("nan")
                out[r]["truth_noise"] = median([b for _, b in pairs]) if pairs else float("nan")
            return out

        out = {
            w: {
                e: {
                    "psnr": median(self.values[(w, e)][0]),
                    "ssim": median(self.values[(w, e)][1]),
                    "beats_unedited": self.wins[(w, e)] / self.count if self.count else float("nan"),
                    "regions": region_medians(self.regions[(w, e)], self.noise[(w, e)]),
                    "unedited_regions": region_medians(self.unedited_regions[(w, e)]),
                }
                for e in ENVMAP_KEYS
            }
            for w in WARP_NAMES
        }
        out["unedited"] = {"psnr": median(self.unedited[0]), "ssim": median(self.unedited[1])}
        out["count"] = self.count
        out["relight"] = self.relight
        out["grain"] = self.grain
        out["lamp_emission"] = self.lamp_emission
        return out


def _psnr(a: np.ndarray, b: np.ndarray, mask: np.ndarray) -> float:
    """PSNR (dB) of two uint8 images over ``mask``."""
    d = a[mask].astype(np.float64) - b[mask].astype(np.float64)
    return float(10 * np.log10(255.0**2 / max(float(np.mean(d * d)), 1e-10)))


def _noise_level(image: np.ndarray, mask: np.ndarray) -> float:
    """Noise std (sRGB levels) of ``image``'s gray level over ``mask`` two pixels in from its border
    (``augment.edit.grain.region_noise``; NaN with fewer than 30 such pixels)."""
    from augment.edit.grain import region_noise

    level = region_noise(cv2.cvtColor(image, cv2.COLOR_RGB2GRAY), mask)
    return float("nan") if level is None else float(level)


def _fidelity(models, pose_files, size, max_pairs=24, seed=0, relight=True, grain=True, lamp_emission=None) -> dict:
    """Stand-in renders of real models (:func:`render_shaded`) closed and opened; ``fidelity_real.*``."""
    from augment.edit import PartMotion, car_stats, render_scene
    from augment.edit.movable import render_opened

    rng = np.random.default_rng(seed)
    acc = _FidelityAccumulator(relight, grain, lamp_emission)
    for cars in pose_files:
        if acc.count >= max_pairs:
            break
        scene = build_scene(models, cars, size)
        state = render_scene(scene)
        stats = car_stats(scene, state)
        for i, (car, st) in enumerate(zip(scene.cars, stats, strict=True)):
            if acc.count >= max_pairs or st.visible_pixels < 3000 or st.truncation > 0.05:
                continue
            cands = [p for p in car.parts.movable() if st.part_pixels.get(p, 0) >= 200]
            if not cands:
                continue
            part = str(rng.choice(cands))
            lo, hi = car.parts.parts[part].angle_range_deg
            angle = float(np.deg2rad(rng.uniform(lo + 0.3 * (hi - lo), lo + 0.8 * (hi - lo))))
            motion = (PartMotion(part, angle),)
            gt = render_shaded(scene, {i: motion})
            # Region: the opened part in the ground truth, where it is the nearest surface.
            op = render_opened(car, motion, scene.K, *scene.size)
            if op is None:
                continue
            region = np.zeros(scene.size, bool)
            sl = op.crop.slices
            other = (state.mesh_id[sl] >= 0) & (state.mesh_id[sl] != i) & (state.depth[sl] < op.raster.depth)
            region[sl] = op.moved & ~other
            if region.sum() < 100:
                continue
            acc.measure(scene, i, motion, gt, region)
    return acc.result()


# ------------------------------------------------------------------------- fidelity on paired renders


def paired_world_settings(
    pairs: int,
    resolution: tuple[int, int],
    world_models: str = "synthetic",
    models_dir: str | None = None,
    parts_dir: str | None = None,
    poses_dir: str | None = None,
) -> dict:
    """``ensure_world`` settings of the paired world the fidelity benchmark measures on (no train/test
    images: only ``pairs`` paired renders)."""
    s = {
        "num_images": 0,
        "num_test_images": 0,
        "paired": True,
        "num_pairs": int(pairs),
        "resolution": tuple(int(x) for x in resolution),
        "seed": 0,
    }
    if world_models == "real":
        s.update(
            models_dir=str(models_dir), parts_dir=str(_parts_folder(models_dir, parts_dir)), poses_dir=str(poses_dir)
        )
    elif world_models != "synthetic":
        raise SystemExit(f"world_models must be synthetic or real, got {world_models!r}")
    return s


def _parts_folder(models_dir, parts_dir) -> Path:
    """``parts_dir`` as a folder of ``<model>.json``; ``auto``: automatic annotations of ``models_dir``
    written once under ``outputs/cache/parts_auto/<digest of the model files>``."""
    if parts_dir is not None and str(parts_dir) != "auto":
        return Path(parts_dir)
    import hashlib

    from augment.annotate import annotate_checked
    from augment.annotate.batch import ANNOTATOR_VERSION
    from augment.parts import save_parts
    from datamodules.apollocar3d import load_car_model

    files = sorted(Path(models_dir).glob("*.json"))
    if not files:
        raise SystemExit(f"{models_dir}: no car model *.json files to annotate")
    h = hashlib.sha256(f"annotator {ANNOTATOR_VERSION}".encode())
    for f in files:
        h.update(f.name.encode())
        h.update(f.read_bytes())
    out = cache_dir("parts_auto") / h.hexdigest()[:16]
    if not out.is_dir():
        tmp = out.with_name(f"{out.name}.tmp-{os.getpid()}")
        tmp.mkdir(parents=True, exist_ok=True)
        for f in files:
            m = load_car_model(f)
            outcome = annotate_checked(m.vertices, m.faces, m.name, m.car_type)
            if outcome.ok:  # a model failing its checks gets no file, as with vusnet-parts annotate
                save_parts(outcome.annotation, tmp / f"{m.name}.json")
            else:
                print(f"{f}: no automatic annotation ({outcome.reason})")
        try:
            tmp.rename(out)
        except OSError:
            if not out.is_dir():
                raise
    return out


class PairedWorldScenes:
    """Edit scenes of a paired world's pairs: the closed image, K and every car of ``opening.json`` with
    its model (``car_models_json``), part annotation (``parts``) and pose."""

    def __init__(self, world_dir: str | Path):
        import csv

        self.root = Path(world_dir)
        table = self.root / "car_models.csv"
        if not table.is_file():
            raise FileNotFoundError(f"{table}: missing (not a synthetic world)")
        with table.open() as fh:
            self.names = {int(r["id"]): r["name"] for r in csv.DictReader(fh)}
        self._models: dict[str, tuple] = {}

    def model(self, name: str):
        if name not in self._models:
            from augment.parts import load_parts
            from datamodules.apollocar3d import load_car_model

            m = load_car_model(self.root / "car_models_json" / f"{name}.json")
            pp = self.root / "parts" / f"{name}.json"
            self._models[name] = (m, load_parts(pp, num_faces=len(m.faces)) if pp.is_file() else None)
        return self._models[name]

    def scene(self, pair):
        """``augment.edit.Scene`` of a ``PairedSample`` (its closed image)."""
        from augment.edit.scene import Scene, SceneCar

        meta = pair.opening
        where = self.root / "paired" / pair.pair_id / "opening.json"
        H, W = pair.closed.shape[:2]
        if list(meta.get("image_size", [])) != [W, H]:
            raise ValueError(f"{where}: image_size {meta.get('image_size')} is not closed.png's {[W, H]}")
        cars = []
        for j, c in enumerate(meta["cars"]):
            if int(c["car_id"]) not in self.names:
                raise ValueError(f"{where}: cars[{j}].car_id {c['car_id']} is not in {self.root / 'car_models.csv'}")
            name = self.names[int(c["car_id"])]
            m, parts = self.model(name)
            cars.append(
                SceneCar(
                    vertices=m.vertices,
                    faces=m.faces,
                    pose=np.asarray(c["pose"], np.float64),
                    parts=parts,
                    model=name,
                    car_id=int(c["car_id"]),
                )
            )
        i = int(meta["car_index"])
        if not 0 <= i < len(cars) or cars[i].model != meta["model"]:
            raise ValueError(f"{where}: car_index {i} does not name model {meta['model']!r} in cars")
        return Scene(image=pair.closed, K=np.asarray(meta["K"], np.float64), cars=cars, image_id=pair.pair_id)


def _emission(value) -> float | None:
    """The ``lamp_emission=`` option: empty / ``null`` for the edit's default, else a positive number."""
    if value in (None, "", "null", "none", "default"):
        return None
    try:
        x = float(value)
    except ValueError:
        x = float("nan")
    if not (np.isfinite(x) and x > 0):
        raise SystemExit(f"lamp_emission must be a positive number, got {value!r}")
    return x


def paired_fidelity(
    world_dir: str | Path,
    min_region: int = 50,
    relight: bool = True,
    grain: bool = True,
    lamp_emission: float | None = None,
) -> dict:
    """Fidelity over every pair of a paired world (``fidelity.*``); pairs whose opened part shows fewer
    than ``min_region`` pixels in the ground truth are skipped and counted (``skipped_small_region``)."""
    from augment.edit import PartMotion
    from datamodules.synthetic import load_pairs

    scenes = PairedWorldScenes(world_dir)
    acc = _FidelityAccumulator(relight, grain, lamp_emission)
    pairs = load_pairs(world_dir)
    skipped = 0
    for pair in pairs:
        region = pair.part_mask
        if int(region.sum()) < min_region:
            skipped += 1
            continue
        scene = scenes.scene(pair)
        motion = (PartMotion(pair.opening["part"], float(pair.opening["angle_rad"])),)
        acc.measure(
            scene, int(pair.opening["car_index"]), motion, pair.opened, region, pair.opening.get("light"), pair.lit
        )
    out = acc.result()
    out["pairs"] = len(pairs)
    out["skipped_small_region"] = skipped
    return out


def _print_fidelity(title: str, fid: dict) -> None:
    print(f"\n{title} ({fid['count']} pairs, median over the opened part's region)")
    rows = [
        [w, e, fid[w][e]["psnr"], fid[w][e]["ssim"], f"{fid[w][e]['beats_unedited']:.2f}"]
        for w in WARP_NAMES
        for e in ENVMAP_KEYS
    ]
    rows.append(["unedited (closed image)", "-", fid["unedited"]["psnr"], fid["unedited"]["ssim"], "-"])
    print_table(["warp", "envmap", "PSNR dB", "SSIM", "PSNR beats unedited"], rows)
    emission = fid.get("lamp_emission")
    print(
        f"\nmedian PSNR dB by region (pairs with >= {MIN_REGION_PIXELS} pixels of it), relight={fid['relight']}, "
        f"lamp_emission={'default' if emission is None else emission}"
    )
    rows = []
    for w in WARP_NAMES:
        for e in ENVMAP_KEYS:
            reg, une = fid[w][e]["regions"], fid[w][e]["unedited_regions"]
            rows.append([w, e] + [f"{reg[r]['psnr']:.2f} ({reg[r]['count']})" for r in REGIONS])
            rows.append(["  unedited, same pixels", ""] + [f"{une[r]['psnr']:.2f}" for r in REGIONS])
    print_table(["warp", "envmap", *REGIONS], rows)
    print(f"\nmedian noise level by region, edit / truth (sRGB levels, high-pass MAD), grain={fid['grain']}")
    noisy = [r for r in REGIONS if r != "lamps"]
    rows = [
        [w, e]
        + [f"{fid[w][e]['regions'][r]['noise']:.2f} / {fid[w][e]['regions'][r]['truth_noise']:.2f}" for r in noisy]
        for w in WARP_NAMES
        for e in ENVMAP_KEYS
    ]
    print_table(["warp", "envmap", *noisy], rows)


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(x) for x in str(text).lower().replace(",", "x").split("x"))
    except ValueError:
        raise SystemExit(f"fidelity_resolution must be WxH, got {text!r}") from None
    return w, h


def main(argv: list[str]) -> dict:
    args = parse_kv(
        argv,
        {
            "repeat": 3,
            "train_width": 1333,
            "speed": True,
            "fidelity": False,
            "files": 6,
            "fidelity_source": "synthetic",
            "pairs": 24,
            "fidelity_resolution": "846x677",
            "world_models": "synthetic",
            "world": "",
            "models_dir": str(SHARED_DIR / "apollocar3d" / "car_models_json"),
            "parts_dir": "auto",
            "poses_dir": str(SHARED_DIR / "apollocar3d" / "car_poses"),
            "relight": True,
            "grain": True,
            "lamp_emission": "",
            "out": "",
        },
    )
    source = args["fidelity_source"]
    emission = _emission(args["lamp_emission"])
    if source not in ("synthetic", "real", "both"):
        raise SystemExit(f"fidelity_source must be synthetic, real or both, got {source!r}")
    import numba

    numba.set_num_threads(1)
    cv2.setNumThreads(1)
    half = (1692, 1355)
    result: dict = {}
    need_real = args["speed"] or (args["fidelity"] and source in ("real", "both"))
    if need_real:
        models, poses = load_real(Path(args["models_dir"]), args["parts_dir"], Path(args["poses_dir"]))
        poses = poses[: args["files"]]
        result.update(models=sorted(models), pose_files=len(poses))
    if args["speed"]:
        tw = args["train_width"]
        train = (tw, int(round(tw * 2710 / 3384)))
        from augment.edit import STAGES

        result.update(ms_per_vehicle={}, resolution={"half": list(half), "train": list(train)})
        rows = []
        for res_name, size in (("half", half), ("train", train)):
            for warp in ("inverse", "forward_knn"):
                med, n = _speed(models, poses, size, warp, args["repeat"])
                key = warp if res_name == "half" else f"{warp}@train"
                result["ms_per_vehicle"][key] = med
                result["ms_per_vehicle"][key]["vehicles"] = n
                rows.append([f"{size[0]}x{size[1]}", warp, n] + [med[s] for s in STAGES + ("total",)])
        print("median ms per edited vehicle (one core)")
        print_table(["resolution", "warp", "vehicles", *STAGES, "total"], rows)
    if args["fidelity"] and source in ("synthetic", "both"):
        if args["world"]:
            world = Path(args["world"])
        else:
            from datamodules.synthetic import ensure_world

            settings = paired_world_settings(
                args["pairs"],
                _size(args["fidelity_resolution"]),
                args["world_models"],
                args["models_dir"],
                args["parts_dir"],
                args["poses_dir"],
            )
            world = ensure_world(settings, progress=False)
        fid = paired_fidelity(world, relight=args["relight"], grain=args["grain"], lamp_emission=emission)
        fid["world"] = str(world)
        fid["world_models"] = args["world_models"] if not args["world"] else "given"
        result["fidelity"] = fid
        _print_fidelity(f"fidelity, synthetic world paired renders ({world.name})", fid)
    if args["fidelity"] and source in ("real", "both"):
        fid = _fidelity(
            models,
            poses,
            half,
            max_pairs=args["pairs"],
            relight=args["relight"],
            grain=args["grain"],
            lamp_emission=emission,
        )
        result["fidelity_real"] = fid
        _print_fidelity(f"fidelity, real models, stand-in renders at {half[0]}x{half[1]}", fid)
    write_json(result, "augment", args["out"] or None)
    return result
