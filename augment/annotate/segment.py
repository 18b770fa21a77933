"""Automatic part annotation of an ApolloCar3D CAD model (``vusnet-parts/1``).

Pipeline (all geometry; no per-model constants):

1. :func:`augment.annotate.frame.estimate_frame` establishes front / left / up from the mesh.
2. :func:`augment.annotate.landmarks.find_landmarks` measures wheels, roof, windshield base (cowl), bonnet
   front edge, rear glass base / boot deck and belt line in canonical ``(F, L, U)`` coordinates.
3. Only *exterior* faces (seen from outside in at least one of many views) are labelled. Each face's
   normal is oriented away from the body's core (the segment between the axles at mid height), because
   ApolloCar3D face winding is inconsistent.
4. Parts are regions of the exterior surface bounded by the landmarks, chosen by face centroid and
   oriented normal, in priority order lights > bonnet > trunk > doors (so parts are disjoint):

   * doors: side-facing faces between the wheel arches (outside the arch circles), from the sill to the
     roof rail, split at a B-pillar placed at 47% of the door run from its rear; left/right by sign of L.
     A door run shorter than :data:`MIN_FOUR_DOOR_RUN` gives one door per side (door_fl / door_fr).
   * bonnet: upward-facing faces between the bonnet's front edge and the cowl, above the fascia.
   * trunk: sedans (a boot deck of at least ``MIN_BOOT_DECK``, or ``car_type == "3x"``) get the lid =
     deck behind the rear glass plus the rear panel down to the lid's lower edge; other cars get a
     tailgate = rear-facing surface from the roof's rear edge down to the bumper.
   * head/taillights: front/rear-facing faces at the outer corners in a band at light height (below the
     bonnet's front edge; below the deck / belt at the rear).
5. Hinges (see :mod:`augment.annotate.hinges`): doors at their front vertical edge, bonnet at its
   windshield edge, trunk/tailgate at its roof edge; signed so that a positive angle opens the part away
   from the body; the default range shrinks in 5 degree steps while opening would penetrate the body.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from augment.annotate.frame import CarFrame, estimate_frame
from augment.annotate.landmarks import MIN_BOOT_DECK, Landmarks, find_landmarks
from augment.annotate.mesh import SilhouetteHull, face_geometry, sample_surface, sphere_directions, visible_faces
from augment.parts import Part, PartAnnotation

#: Door run (front door's front edge to rear door's rear edge, metres) below which a car has one door a side.
MIN_FOUR_DOOR_RUN = 1.45
#: A door face's vertices lie within this distance (metres) of its door's run along the length.
DOOR_FACE_MARGIN = 0.3
#: Front door length as a fraction of the door run (B-pillar placement).
FRONT_DOOR_FRACTION = 0.53
#: Surface samples used for frame, landmarks and hull (fixed for determinism).
NUM_SAMPLES = 60000
#: A face whose centroid lies deeper than this inside the visual hull is not outer surface (metres).
SHELL_DEPTH = 0.05
#: Lights lie within this depth (metres) of the car's front-most / rear-most surface.
LIGHT_DEPTH = 0.06
#: Centroid distance (metres) within which a face counts as the mirror image of another.
MIRROR_TOL = 0.02
MIRROR_NAME = {
    "door_fl": "door_fr",
    "door_fr": "door_fl",
    "door_bl": "door_br",
    "door_br": "door_bl",
    "headlight_left": "headlight_right",
    "headlight_right": "headlight_left",
    "taillight_left": "taillight_right",
    "taillight_right": "taillight_left",
}


@dataclass
class MeshView:
    """A mesh in canonical coordinates with the per-face quantities the segmentation uses.

    Attributes:
        vertices: (V, 3) canonical ``(F, L, U)`` metres. faces: (F, 3) 0-based.
        centroid: (F, 3) canonical. normal: (F, 3) unit, oriented away from the body core.
        area: (F,) m^2. exterior: (F,) bool, seen from outside.
        samples: (N, 3) canonical surface samples; sample_face: (N,) their face.
    """

    vertices: np.ndarray
    faces: np.ndarray
    centroid: np.ndarray
    normal: np.ndarray
    area: np.ndarray
    exterior: np.ndarray
    samples: np.ndarray
    sample_face: np.ndarray
    landmarks: Landmarks | None = None
    partner: np.ndarray | None = None  # (F,) mirror face index or -1
    hull: SilhouetteHull | None = None  # of the samples and their mirror images
    mirror: np.ndarray | None = None  # (N,) sample nearest to each sample's mirror image, -1: none near


def core_point(points: np.ndarray, lm: Landmarks) -> np.ndarray:
    """(N, 3) nearest point of the body core: the axle-to-axle segment on the symmetry plane, clamped to
    heights between the wheel radius and 45% of the car height. Normals point away from it."""
    core = np.zeros_like(points)
    core[:, 0] = np.clip(points[:, 0], lm.rear_axle, lm.front_axle)
    core[:, 2] = np.clip(points[:, 2], lm.wheel_radius, 0.45 * lm.height)
    return core


def orient_normals(centroid: np.ndarray, normal: np.ndarray, lm: Landmarks) -> np.ndarray:
    """Flip each face normal to point away from :func:`core_point` (winding is unreliable)."""
    away = centroid - core_point(centroid, lm)
    s = np.sign((normal * away).sum(1))
    s[s == 0] = 1.0
    return normal * s[:, None]


def prepare(
    vertices: np.ndarray, faces: np.ndarray, frame: CarFrame | None = None, seed: int = 0
) -> tuple[CarFrame, MeshView]:
    """Frame, landmarks, canonical mesh, oriented normals and exterior faces of a model."""
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    if frame is None:
        frame = estimate_frame(vertices, faces, seed=seed)
    cv = frame.to_canonical(vertices)
    pts, pf = sample_surface(cv, faces, NUM_SAMPLES, seed)
    lm = find_landmarks(pts)
    centroid, normal, area = face_geometry(cv, faces)
    normal = orient_normals(centroid, normal, lm)
    # Recentre the view sphere on the bounding-box centre so that views frame the car.
    box_centre = 0.5 * (cv.min(0) + cv.max(0))
    seen = visible_faces(cv - box_centre, faces, sphere_directions(40), size=256)
    # Seen faces can still be inner surfaces (cabin parts seen through missing glass): keep only faces on
    # the outer shell, i.e. near the boundary of the visual hull of the whole mesh.
    shell = SilhouetteHull.build(pts).depth_inside(centroid) < SHELL_DEPTH
    partner = mirror_partner(centroid, area)
    exterior = (seen > 0) & shell
    has = partner >= 0
    exterior[has] |= exterior[partner[has]]
    # The car is symmetric, the samples are not: region tests use the hull of samples and their mirror.
    hull = SilhouetteHull.build(np.concatenate([pts, pts * np.array([1.0, -1.0, 1.0])]))
    return frame, MeshView(
        vertices=cv,
        faces=faces,
        centroid=centroid,
        normal=normal,
        area=area,
        exterior=exterior,
        samples=pts,
        sample_face=pf,
        landmarks=lm,
        partner=partner,
        hull=hull,
    )


def mirror_partner(centroid: np.ndarray, area: np.ndarray, tol: float = MIRROR_TOL) -> np.ndarray:
    """(F,) int64 index of the face mirroring each face across the symmetry plane L = 0 (centroid within
    ``tol`` metres and area within 20%), -1 where the mesh has none."""
    d, j = cKDTree(centroid).query(centroid * np.array([1.0, -1.0, 1.0]))
    ok = (d <= tol) & (np.abs(area[j] - area) <= 0.2 * np.maximum(area, 1e-12))
    return np.where(ok, j, -1).astype(np.int64)


def symmetrize(regions: Regions, partner: np.ndarray) -> None:
    """Make the candidate masks mirror symmetric where the mesh is (in place): a face joins a part when
    its mirror face joins the part's mirror (left <-> right) or, for centre parts, the part itself.
    Random sampling and view placement are not symmetric; the car is."""
    has = partner >= 0
    old = {k: v.copy() for k, v in regions.masks.items()}
    for name, m in regions.masks.items():
        twin = MIRROR_NAME.get(name, name)
        if twin in old:
            m[has] |= old[twin][partner[has]]


#: A surface sample's mirror image counts as found when a sample lies within this distance (metres).
MIRROR_SAMPLE_TOL = 0.04
#: Faces with fewer surface samples than this keep their own decision (extended through their mirror face).
MIN_FACE_SAMPLES = 3
LEFT_RIGHT_PAIRS = tuple((a, b) for a, b in MIRROR_NAME.items() if a.endswith(("_fl", "_bl", "_left")))


def mirror_agree(regions: Regions, mv: MeshView, mode: str = "intersection") -> None:
    """Make each left/right part pair agree across the symmetry plane at the surface (in place).

    :func:`symmetrize` pairs faces whose centroids mirror each other, which holds only where the two
    sides are triangulated alike. Here each surface sample is compared with the sample nearest to its
    mirror image: with ``mode="intersection"`` a sample stays in a side part only where that mirror
    sample lies in the twin part; with ``"union"`` it also joins the part where the mirror sample does.
    Where no sample lies within :data:`MIRROR_SAMPLE_TOL` of the mirror image (the mesh itself is not
    symmetric there) the sample keeps its own decision. A face keeps or joins the part when most of its
    samples do; faces too small to be sampled keep their own decision.
    """
    j = mirror_samples(mv)
    found = j >= 0
    own_side = {+1: mv.samples[:, 1] > 0, -1: mv.samples[:, 1] < 0}
    nf = len(mv.faces)
    count = np.bincount(mv.sample_face, minlength=nf)
    sampled = count >= MIN_FACE_SAMPLES
    for left, right in LEFT_RIGHT_PAIRS:
        if left not in regions.masks or right not in regions.masks:
            continue
        in_left, in_right = regions.masks[left][mv.sample_face], regions.masks[right][mv.sample_face]
        if mode == "intersection":
            keep_left = in_left & (~found | in_right[j])
            keep_right = in_right & (~found | in_left[j])
        elif mode == "union":
            keep_left = in_left | (found & in_right[j] & own_side[+1])
            keep_right = in_right | (found & in_left[j] & own_side[-1])
        else:
            raise ValueError(f"mirror_agree: mode must be 'intersection' or 'union', got {mode!r}")
        for name, keep in ((left, keep_left), (right, keep_right)):
            kept = np.bincount(mv.sample_face, weights=keep.astype(np.float64), minlength=nf)
            regions.masks[name] = np.where(sampled, kept >= 0.5 * count, regions.masks[name])


def pair_asymmetry(mv: MeshView, left: np.ndarray, right: np.ndarray) -> tuple[float, float, float]:
    """How far two (F,) bool face masks are from mirror images: ``(score, centroid offset m, area
    ratio)`` of their covered surfaces (``augment.annotate.checks.covered_surface``); ``score`` is the
    offset over :data:`~augment.annotate.checks.SYMMETRIC_CENTROID_M` plus the area ratio's distance
    from 1 over :data:`~augment.annotate.checks.SYMMETRIC_AREA_TOL` (below 1 passes both limits)."""
    from augment.annotate.checks import SYMMETRIC_AREA_TOL, SYMMETRIC_CENTROID_M, covered_surface

    if not left.any() or not right.any():
        return float("inf"), float("inf"), float("nan")
    a_l, c_l = covered_surface(mv.vertices, mv.faces, np.nonzero(left)[0], mv.normal, mv.area)
    a_r, c_r = covered_surface(mv.vertices, mv.faces, np.nonzero(right)[0], mv.normal, mv.area)
    offset = float(np.linalg.norm(c_l * np.array([1.0, -1.0, 1.0]) - c_r))
    ratio = a_l / max(a_r, 1e-12)
    score = max(offset / SYMMETRIC_CENTROID_M, abs(ratio - 1.0) / SYMMETRIC_AREA_TOL)
    return score, offset, ratio


#: Grid cell (metres) on which :func:`reconcile_pair` compares the two sides of a pair.
RECONCILE_CELL = 0.02
#: Pairs whose best segmentation scores this or more (:func:`pair_asymmetry`) are reconciled.
RECONCILE_ABOVE = 0.8
#: A part stays close to its geometric segmentation (the face-mirrored candidate masks): it keeps at
#: least ``1 - FIDELITY`` of that area and adds at most ``FIDELITY`` of it, whichever variant or
#: reconciliation makes the pair symmetric (a back door never takes over the front door's window).
FIDELITY = 0.25
#: Lamps are small and their region is a box around the corner: their segmentation is looser.
LAMP_FIDELITY = 0.5


def reconcile_pair(
    mv: MeshView,
    left: np.ndarray,
    right: np.ndarray,
    candidates: tuple[np.ndarray, np.ndarray],
    reference: tuple[np.ndarray, np.ndarray] | None = None,
    fidelity: float = FIDELITY,
):
    """Toggle faces of a left/right pair until their covered surfaces coincide after reflection.

    Both sides are sampled densely and projected, the left one reflected, on the plane across the
    pair's mean normal; on a :data:`RECONCILE_CELL` grid the cells covered by one side only are counted,
    and faces of ``candidates`` ((F,) bool per side: the faces any segmentation gave that side) are added
    or removed greedily while that count falls. Each side stays within ``fidelity`` of its
    ``reference`` mask ((F,) bool per side; default: the masks given), by face area. Returns the new
    (F,) bool masks.
    """
    flip = np.array([1.0, -1.0, 1.0])
    faces_l = np.nonzero(candidates[0] | left)[0]
    faces_r = np.nonzero(candidates[1] | right)[0]
    both = np.concatenate([faces_l, faces_r])
    reflect = np.where((np.arange(len(both)) < len(faces_l))[:, None], flip, 1.0)  # left side onto the right
    n = (mv.normal[both] * reflect * mv.area[both, None]).sum(0)
    n /= max(np.linalg.norm(n), 1e-12)
    u = np.cross(n, [1.0, 0.0, 0.0] if abs(n[0]) < 0.9 else [0.0, 1.0, 0.0])
    u /= np.linalg.norm(u)
    w = np.cross(n, u)

    def face_cells(face_ids: np.ndarray, reflect: bool) -> list[np.ndarray]:
        cells = []
        for f in face_ids:
            tri = mv.vertices[mv.faces[f]] * (flip if reflect else 1.0)
            k = int(np.clip(mv.area[f] * 4.0 / RECONCILE_CELL**2, 3, 4000))
            r = np.random.default_rng(int(f)).random((k, 2))
            r = np.where(r.sum(1, keepdims=True) > 1, 1 - r, r)
            p = tri[0] + r[:, :1] * (tri[1] - tri[0]) + r[:, 1:] * (tri[2] - tri[0])
            cells.append(np.floor(np.stack([p @ u, p @ w], 1) / RECONCILE_CELL).astype(np.int64))
        return cells

    raw = face_cells(faces_l, True) + face_cells(faces_r, False)
    flat = np.concatenate(raw)
    flat -= flat.min(0)
    keys, inverse = np.unique(flat[:, 0] * (int(flat[:, 1].max()) + 1) + flat[:, 1], return_inverse=True)
    bounds = np.cumsum([0] + [len(c) for c in raw])
    cells = [np.unique(inverse[bounds[i] : bounds[i + 1]]) for i in range(len(raw))]
    side = np.r_[np.zeros(len(faces_l), int), np.ones(len(faces_r), int)]
    selected = np.r_[left[faces_l], right[faces_r]]
    count = np.zeros((2, len(keys)), np.int64)
    for i in np.nonzero(selected)[0]:
        count[side[i], cells[i]] += 1
    ref = reference if reference is not None else (left, right)
    in_ref = np.r_[ref[0][faces_l], ref[1][faces_r]]
    area = mv.area[both]
    ref_area = np.array([float(mv.area[ref[k]].sum()) for k in (0, 1)])
    kept = np.array([area[(side == k) & selected & in_ref].sum() for k in (0, 1)])
    added = np.array([area[(side == k) & selected & ~in_ref].sum() for k in (0, 1)])
    for _ in range(4 * len(selected)):
        best, best_gain = -1, 0
        for i in range(len(selected)):
            c, own, other, k = cells[i], count[side[i]], count[1 - side[i]], side[i]
            sign = -1.0 if selected[i] else 1.0
            if in_ref[i] and kept[k] + sign * area[i] < (1 - fidelity) * ref_area[k]:
                continue
            if not in_ref[i] and added[k] + sign * area[i] > fidelity * ref_area[k]:
                continue
            if selected[i]:
                lost = c[own[c] == 1]
                gain = int((other[lost] > 0).sum()) - int((other[lost] == 0).sum())
            else:
                new = c[own[c] == 0]
                gain = int((other[new] == 0).sum()) - int((other[new] > 0).sum())
            if gain < best_gain:
                best, best_gain = i, gain
        if best < 0:
            break
        selected[best] = not selected[best]
        count[side[best], cells[best]] += 1 if selected[best] else -1
        (kept if in_ref[best] else added)[side[best]] += area[best] if selected[best] else -area[best]
    new_l, new_r = np.zeros_like(left), np.zeros_like(right)
    new_l[faces_l[selected[: len(faces_l)]]] = True
    new_r[faces_r[selected[len(faces_l) :]]] = True
    return new_l, new_r


def mirror_samples(mv: MeshView) -> np.ndarray:
    """(N,) index of the sample nearest to each sample's mirror image, -1 where none is within
    :data:`MIRROR_SAMPLE_TOL` (computed once per mesh view)."""
    if mv.mirror is None:
        d, j = cKDTree(mv.samples).query(mv.samples * np.array([1.0, -1.0, 1.0]))
        mv.mirror = np.where(d <= MIRROR_SAMPLE_TOL, j, -1)
    return mv.mirror


def _faces_mirroring(mv: MeshView, mirror: np.ndarray, twin: np.ndarray, sign: int) -> np.ndarray:
    """(F,) bool: exterior faces on the ``sign`` side of L = 0 with a sample whose mirror sample lies in a
    face of ``twin`` ((F,) bool): the faces a part may take over by reflection of its twin."""
    hit = (mirror >= 0) & (sign * mv.samples[:, 1] > 0)
    hit[hit] = twin[mv.sample_face[mirror[hit]]]
    out = np.zeros(len(mv.faces), dtype=bool)
    out[mv.sample_face[hit]] = True
    return out & mv.exterior


def _faithful(mv: MeshView, mask: np.ndarray, reference: np.ndarray, fidelity: float) -> bool:
    """Whether ``mask`` stays within ``fidelity`` of ``reference`` ((F,) bool), by face area."""
    ref_area = float(mv.area[reference].sum())
    kept = float(mv.area[mask & reference].sum())
    added = float(mv.area[mask & ~reference].sum())
    return kept >= (1 - fidelity) * ref_area and added <= fidelity * ref_area


def choose_symmetric(
    regions: Regions,
    variants: dict[str, dict[str, np.ndarray]],
    mv: MeshView,
    reference: dict[str, np.ndarray] | None = None,
) -> dict:
    """For each left/right pair, take the candidate segmentation (``variants``: name -> masks, in order
    of preference) whose two sides are most nearly mirror images (:func:`pair_asymmetry`) among those
    within :data:`FIDELITY` (lamps :data:`LAMP_FIDELITY`) of ``reference`` (default: the first
    variant); a later
    variant must be clearly better (by 0.1) to replace an earlier one. Sets ``regions.masks`` in place and
    returns the choice per pair with its figures.

    Pairs are taken in :data:`PRIORITY` order and judged on the faces :func:`assign` will leave them
    (without those of the parts before them), so the figures are those of the final annotation.
    """
    reference = reference if reference is not None else next(iter(variants.values()))
    chosen = {}
    taken = np.zeros(len(mv.faces), dtype=bool)
    pairs = sorted(LEFT_RIGHT_PAIRS, key=lambda pair: PRIORITY.index(pair[0]))
    for left, right in pairs:
        for k in PRIORITY[: PRIORITY.index(left)]:
            if k not in (left, right) and k in regions.masks:
                taken |= regions.masks[k]
        ref = (reference[left] & ~taken, reference[right] & ~taken)
        fidelity = LAMP_FIDELITY if left.startswith(("head", "tail")) else FIDELITY
        best = None
        for name, masks in variants.items():
            if left not in masks or right not in masks:
                continue
            pair = (masks[left] & ~taken, masks[right] & ~taken)
            if not all(_faithful(mv, m, r, fidelity) for m, r in zip(pair, ref, strict=True)):
                continue
            score, offset, ratio = pair_asymmetry(mv, *pair)
            if best is None or score < best[1] - 0.1:
                best = (name, score, offset, ratio)
        if best is None:
            continue
        name, score, offset, ratio = best
        mask_l, mask_r = variants[name][left] & ~taken, variants[name][right] & ~taken
        if score >= RECONCILE_ABOVE:
            # Reconciling never moves a door's border into its neighbour or a lamp into another lamp;
            # lamps may take faces of the bonnet and trunk regions, which they precede in PRIORITY.
            lamp = left.startswith(("head", "tail"))
            others = np.any(
                [
                    m
                    for k, m in regions.masks.items()
                    if k not in (left, right) and not (lamp and k in ("bonnet", "trunk"))
                ],
                axis=0,
            )
            cand = tuple(
                (
                    np.any([v[k] for v in variants.values() if k in v], axis=0)
                    | _faces_mirroring(mv, mirror_samples(mv), twin_mask, sign)
                )
                & ~others
                & ~taken
                for k, twin_mask, sign in ((left, mask_r, +1), (right, mask_l, -1))
            )
            new_l, new_r = reconcile_pair(mv, mask_l, mask_r, cand, ref, fidelity)
            new = pair_asymmetry(mv, new_l, new_r)
            if new[0] < score:
                mask_l, mask_r, name = new_l, new_r, f"{name}+reconciled"
                score, offset, ratio = new
        regions.masks[left], regions.masks[right] = mask_l, mask_r
        chosen[f"{left}/{right}"] = {"variant": name, "offset_m": round(offset, 4), "area_ratio": round(ratio, 3)}
    return chosen


@dataclass
class Regions:
    """(F,) bool candidate masks per part name, before disjoint assignment."""

    masks: dict[str, np.ndarray] = field(default_factory=dict)
    tailgate: bool = False
    four_doors: bool = True


def area_majority(mv: MeshView, predicate) -> np.ndarray:
    """(F,) bool: faces with at least half of their area (by surface samples) where ``predicate`` holds.

    ``predicate`` maps canonical points (N, 3) to (N,) bool. Faces with fewer than 3 samples are decided
    by their centroid. Deciding by area rather than by centroid keeps large triangles that straddle a
    region border from tipping the part's area one way (the meshes are not triangulated symmetrically).
    """
    nf = len(mv.faces)
    count = np.bincount(mv.sample_face, minlength=nf)
    hits = np.bincount(mv.sample_face, weights=predicate(mv.samples).astype(np.float64), minlength=nf)
    by_centroid = predicate(mv.centroid)
    return np.where(count >= 3, hits >= 0.5 * np.maximum(count, 1), by_centroid)


def area_matched(mv: MeshView, predicate, candidates: np.ndarray) -> np.ndarray:
    """(F,) bool: faces (among ``candidates``) covering the area where ``predicate`` holds, with the
    total face area matched to the region's sampled area: faces are taken by decreasing in-region share
    while the total stays within half a face of the region's area.

    For small regions (lights) a single large triangle decides the area under a per-face rule, and the
    two sides are triangulated differently; the region's sampled area is the same on both sides.
    """
    nf = len(mv.faces)
    count = np.bincount(mv.sample_face, minlength=nf)
    inside = predicate(mv.samples).astype(np.float64)
    hits = np.bincount(mv.sample_face, weights=inside, minlength=nf)
    share = np.where(count > 0, hits / np.maximum(count, 1), predicate(mv.centroid).astype(np.float64))
    share[~candidates] = 0.0
    target = float((share * mv.area).sum())
    out = np.zeros(nf, dtype=bool)
    total = 0.0
    for f in np.argsort(-share, kind="stable"):
        if share[f] <= 0.0:
            break
        if total + 0.5 * mv.area[f] > target and out.any():
            continue
        out[f] = True
        total += mv.area[f]
    return out


def part_regions(mv: MeshView, car_type: str = "") -> Regions:
    """Candidate face masks of every part from landmarks, surface position and oriented normals."""
    lm = mv.landmarks
    n, ext = mv.normal, mv.exterior
    nF, nL, nU = n[:, 0], n[:, 1], n[:, 2]
    hw, r = lm.half_width, lm.wheel_radius
    out = Regions()

    # Lights: outer corners, light-height band.
    head_top = lm.bonnet_front_height + 0.02
    head_f = lm.front_axle + r + 0.1

    # "On the front/rear surface": within LIGHT_DEPTH of the car's front-most/rear-most surface over the
    # same (L, U), from the mirror-symmetric hull (face normals would make the choice triangulation-bound).
    def near_front(P):
        return mv.hull.extent(0, P)[1] - P[:, 0] < LIGHT_DEPTH

    def near_rear(P):
        return P[:, 0] - mv.hull.extent(0, P)[0] < LIGHT_DEPTH

    def head_box(P):
        return (
            (np.abs(P[:, 1]) > 0.45 * hw)
            & (P[:, 0] > head_f)
            & (P[:, 2] < head_top)
            & (P[:, 2] > head_top - 0.22)
            & near_front(P)
        )

    tail_top = (lm.deck_height if lm.boot_deck_length > 0 else lm.belt_height) + 0.02
    tail_f = lm.rear_axle - r - 0.1

    def tail_box(P):
        return (
            (np.abs(P[:, 1]) > 0.45 * hw)
            & (P[:, 0] < tail_f)
            & (P[:, 2] < tail_top)
            & (P[:, 2] > tail_top - 0.25)
            & near_rear(P)
        )

    left = area_majority(mv, lambda P: P[:, 1] > 0)
    right = area_majority(mv, lambda P: P[:, 1] < 0)
    for name, box, sign in (
        ("headlight_left", head_box, 1),
        ("headlight_right", head_box, -1),
        ("taillight_left", tail_box, 1),
        ("taillight_right", tail_box, -1),
    ):
        out.masks[name] = area_matched(
            mv, lambda P, box=box, sign=sign: box(P) & (sign * P[:, 1] > 0), ext & (left if sign > 0 else right)
        )

    # Bonnet: upward faces from the fascia's top edge back to the windshield base.
    out.masks["bonnet"] = (
        ext
        & (nU > 0.55)
        & area_majority(
            mv,
            lambda P: (np.abs(P[:, 1]) < 0.82 * hw)
            & (P[:, 0] <= lm.bonnet_front + 0.05)
            & (P[:, 0] >= lm.cowl)
            & (P[:, 2] > lm.bonnet_front_height - 0.08),
        )
    )

    # Trunk lid (sedan) or tailgate.
    sedan = lm.boot_deck_length >= MIN_BOOT_DECK or (car_type == "3x" and lm.boot_deck_length > 0)
    out.tailgate = not sedan
    if sedan:
        lid_bottom = 0.75 * lm.deck_height
        trunk = (
            ext
            & ((nU > 0.55) | (nF < -0.5))
            & area_majority(
                mv, lambda P: (np.abs(P[:, 1]) < 0.82 * hw) & (P[:, 0] <= lm.rear_glass_base) & (P[:, 2] >= lid_bottom)
            )
        )
    else:
        top, bottom = lm.deck_height + 0.03, 0.4 * lm.height
        box = area_majority(
            mv,
            lambda P: (np.abs(P[:, 1]) < 0.85 * hw)
            & (P[:, 0] <= lm.rear_glass_base + 0.05)
            & (P[:, 2] <= top)
            & (P[:, 2] >= bottom)
            & (P[:, 0] < lm.rear_axle),
        )
        behind_glass = area_majority(mv, lambda P: P[:, 0] < lm.rear_glass_base - 0.02)
        trunk = ext & box & ((nF < -0.45) | ((nU > 0.5) & behind_glass))
    out.masks["trunk"] = trunk

    # Doors: the side surface between the arches, sill to roof rail.
    door_front = min(lm.front_axle - r - 0.12, lm.cowl + 0.15)
    door_rear = lm.rear_axle + r + 0.05
    arch = r + 0.07

    def door_box(P: np.ndarray) -> np.ndarray:
        F, U = P[:, 0], P[:, 2]
        return (
            (door_front > F)
            & (door_rear < F)
            & (r + 0.03 < U)
            & (lm.height - 0.04 > U)
            & (np.hypot(F - lm.front_axle, U - r) > arch)
            & (np.hypot(F - lm.rear_axle, U - r) > arch)
        )

    # Every vertex out on the same side: big triangles reaching into the cabin are not door panels.
    vl = mv.vertices[mv.faces, 1]
    on_side = (vl.min(1) > 0.6 * hw) | (vl.max(1) < -0.6 * hw)
    # Every vertex within the door run too: a sliver triangle of a coarse mesh that reaches far past the
    # door (a trim line along the whole side) would swing out as a spike when the door opens.
    vf = mv.vertices[mv.faces, 0]
    within = (vf.max(1) < door_front + DOOR_FACE_MARGIN) & (vf.min(1) > door_rear - DOOR_FACE_MARGIN)
    side = ext & on_side & within & (np.abs(nL) > 0.5) & area_majority(mv, door_box)
    run = door_front - door_rear
    out.four_doors = run >= MIN_FOUR_DOOR_RUN
    if out.four_doors:
        b = door_rear + (1.0 - FRONT_DOOR_FRACTION) * run
        ahead = area_majority(mv, lambda P: P[:, 0] > b)
        # ... and on its own side of the B-pillar.
        front = side & ahead & (vf.min(1) > b - DOOR_FACE_MARGIN)
        back = side & ~ahead & (vf.max(1) < b + DOOR_FACE_MARGIN)
        out.masks["door_bl"], out.masks["door_br"] = back & left, back & right
    else:
        front = side
    out.masks["door_fl"], out.masks["door_fr"] = front & left, front & right
    return out


#: Assignment priority: small semantic parts first, then lids, then doors.
PRIORITY = (
    "headlight_left",
    "headlight_right",
    "taillight_left",
    "taillight_right",
    "bonnet",
    "trunk",
    "door_fl",
    "door_fr",
    "door_bl",
    "door_br",
)


def assign(regions: Regions, num_faces: int) -> dict[str, np.ndarray]:
    """Disjoint (N,) int64 face lists per part, by :data:`PRIORITY`; empty parts are dropped."""
    taken = np.zeros(num_faces, dtype=bool)
    parts = {}
    for name in PRIORITY:
        m = regions.masks.get(name)
        if m is None:
            continue
        m = m & ~taken
        taken |= m
        if m.any():
            parts[name] = np.nonzero(m)[0].astype(np.int64)
    return parts


def annotate_mesh(
    vertices: np.ndarray, faces: np.ndarray, model: str, car_type: str = "", seed: int = 0
) -> tuple[PartAnnotation, dict]:
    """Annotate one model. Returns the annotation (model frame coordinates) and a dict of diagnostics
    (frame evidence, landmarks, hinge search results)."""
    from augment.annotate.hinges import fit_hinges

    frame, mv = prepare(vertices, faces, seed=seed)
    regions = part_regions(mv, car_type)
    raw = dict(regions.masks)
    symmetrize(regions, mv.partner)
    symmetrized = dict(regions.masks)
    united = Regions(masks=dict(symmetrized))
    mirror_agree(united, mv, mode="union")
    mirror_agree(regions, mv, mode="intersection")
    variants = {"intersection": dict(regions.masks), "symmetrized": symmetrized, "raw": raw, "union": united.masks}
    symmetry = choose_symmetric(regions, variants, mv, reference=symmetrized)
    face_sets = assign(regions, len(faces))
    parts: dict[str, Part] = {}
    for name, fs in face_sets.items():
        kind = "semantic" if name.startswith(("head", "tail")) else "movable"
        parts[name] = Part(name=name, kind=kind, faces=fs)
    info = {
        "frame_evidence": frame.evidence,
        "landmarks": mv.landmarks.as_dict(),
        "tailgate": regions.tailgate,
        "four_doors": regions.four_doors,
        "symmetry": symmetry,
    }
    info["hinges"] = fit_hinges(parts, mv, frame)
    ann = PartAnnotation(model=model, frame=frame.as_dict(), parts=parts)
    return ann, info
