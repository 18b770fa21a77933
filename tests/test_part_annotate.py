"""Automatic part annotation on the real ApolloCar3D models in ../shared (skipped when absent)."""

from __future__ import annotations

import copy
import json
import time

import numpy as np
import pytest

from augment.annotate import annotate_mesh, check_annotation, estimate_frame, render_sheet
from augment.annotate.mesh import SilhouetteHull, boundary_edges
from augment.camera import pose_to_rt
from augment.parts import Hinge, parse_parts
from augment.vocab import PART_NAMES


@pytest.fixture(scope="module")
def annotated(real_models):
    out = {}
    for m in real_models.values():
        t0 = time.perf_counter()
        ann, info = annotate_mesh(m.vertices, m.faces, m.name, m.car_type)
        out[m.name] = (m, ann, info, time.perf_counter() - t0)
    return out


def test_frame_agrees_with_real_poses(real_models, apollo_shared):
    """Geometry-derived up must be what the devkit's real poses put up (camera y is down)."""
    from datamodules.apollocar3d import load_car_poses

    ups = []
    for p in sorted((apollo_shared / "car_poses").glob("*.json"))[:5]:
        for car in load_car_poses(p):
            R, _ = pose_to_rt(car.pose)
            ups.append(R)
    for m in real_models.values():
        fr = estimate_frame(m.vertices, m.faces)
        cam_up = np.array([R @ fr.up for R in ups])
        assert np.all(cam_up[:, 1] < -0.9), m.name  # camera y is down
        assert np.allclose(np.cross(fr.front, fr.left), fr.up)  # right-handed
        assert abs(fr.front @ fr.up) < 1e-9 and abs(fr.left @ fr.up) < 1e-9


def test_frame_is_not_assumed(real_models):
    """Rotating and mirroring the model file's axes moves the frame with the geometry."""
    m = next(iter(real_models.values()))
    P = np.array([[0, 0, -1], [1, 0, 0], [0, -1, 0]], dtype=float)  # det +1 permutation with flips
    fr0 = estimate_frame(m.vertices, m.faces)
    fr1 = estimate_frame(m.vertices @ P.T, m.faces)
    for k in ("front", "left", "up"):
        assert np.allclose(P @ getattr(fr0, k), getattr(fr1, k)), k


#: Fraction of the shared models that pass every check (40 of 42 when this was written): a regression
#: floor with room for a borderline model, below the 95% target.
PASS_FLOOR = 0.9
#: Checks that hold on every model; ``symmetric`` (and ``mirror``) fail on the few coarsest ones.
ALWAYS = ("present", "disjoint", "hinge_on_boundary", "opens_outward", "lights", "confined")


@pytest.mark.slow
def test_checks_on_real_models(annotated):
    passing = []
    for name, (m, ann, _info, _dt) in annotated.items():
        r = check_annotation(ann, m.vertices, m.faces)
        assert set(ann.parts) == set(PART_NAMES), (name, sorted(ann.parts))
        for check in ALWAYS:
            assert r.passed[check], (name, check, r.problems)
        passing.append(r.ok)
        # the document, with its quality record, validates as a file would
        ann.checks = r.as_record()
        doc = json.loads(json.dumps(ann.to_json()))
        assert doc["checks"]["ok"] == r.ok and set(doc["checks"]["passed"]) >= set(ALWAYS) | {"symmetric"}
        assert parse_parts(doc, name, len(m.faces)).checks == doc["checks"]
    assert np.mean(passing) >= PASS_FLOOR, f"{sum(passing)}/{len(passing)} models pass every check"


def test_symmetric_and_confined_checks_catch_bad_parts(annotated):
    m, ann, _, _ = annotated["xiandai-suonata"]
    assert check_annotation(ann, m.vertices, m.faces).ok
    bad = copy.deepcopy(ann)
    door = bad.parts["door_fl"].faces
    centroid = m.vertices[m.faces[door]].mean(1) @ np.asarray(bad.frame["front"])
    bad.parts["door_fl"].faces = door[centroid > np.median(centroid)]  # the front half of the door only
    r = check_annotation(bad, m.vertices, m.faces)
    assert not r.passed["symmetric"] and "door_fl/door_fr" in r.figures["symmetric"]
    assert r.figures["symmetric"]["door_fl/door_fr"]["centroid_offset_m"] > 0.1
    bad = copy.deepcopy(ann)
    bad.parts["bonnet"].faces = np.union1d(bad.parts["bonnet"].faces, bad.parts["door_bl"].faces)
    del bad.parts["door_bl"], bad.parts["door_br"]  # a bonnet running along the side to the rear
    r = check_annotation(bad, m.vertices, m.faces)
    assert not r.passed["confined"] and r.figures["confined"]["bonnet"]["own_half"] < 0.95


def test_reconciling_a_pair_restores_its_symmetry(real_models):
    from augment.annotate.segment import pair_asymmetry, part_regions, prepare, reconcile_pair, symmetrize

    m = next(mm for mm in real_models.values() if mm.name == "xiandai-suonata")
    _, mv = prepare(m.vertices, m.faces)
    regions = part_regions(mv, m.car_type)
    symmetrize(regions, mv.partner)
    left, right = regions.masks["door_fl"], regions.masks["door_fr"]
    assert pair_asymmetry(mv, left, right)[0] < 1.0
    damaged = left & (mv.centroid[:, 2] < np.median(mv.centroid[left, 2]))  # the door's upper half lost
    score, offset, _ = pair_asymmetry(mv, damaged, right)
    assert score > 1.0 and offset > 0.05
    new_l, new_r = reconcile_pair(mv, damaged, right, (left, right))
    assert pair_asymmetry(mv, new_l, new_r)[0] < 1.0
    assert new_r.sum() >= 0.5 * right.sum() and not (new_l & ~left).any() and not (new_r & ~right).any()


def test_frame_and_axles_when_the_rear_wheels_do_not_touch_the_ground(real_models):
    """CAD models are not always levelled: raising the rear wheels 4 cm above the front ones (as on some
    real models) must not lose the axles."""
    m = next(mm for mm in real_models.values() if mm.name == "xiandai-suonata")
    frame = estimate_frame(m.vertices, m.faces)
    c = frame.to_canonical(m.vertices)
    ref, info = annotate_mesh(m.vertices, m.faces, m.name, m.car_type)
    raised = c.copy()
    rear = (raised[:, 0] < 0) & (raised[:, 2] < 0.3)
    raised[rear, 2] += 0.04
    ann, info2 = annotate_mesh(frame.to_model(raised), m.faces, m.name, m.car_type)
    for axle in ("front_axle", "rear_axle", "wheel_radius"):
        assert info2["landmarks"][axle] == pytest.approx(info["landmarks"][axle], abs=0.05), axle
    assert np.allclose(ann.frame["up"], ref.frame["up"]) and np.allclose(ann.frame["front"], ref.frame["front"])
    assert set(ann.parts) == set(ref.parts)


def _box(lo, hi) -> tuple[np.ndarray, np.ndarray]:
    """A closed box mesh between two canonical corners: (8, 3) vertices, (12, 3) 0-based faces."""
    v = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])], float)
    f = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                  [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]])  # fmt: skip
    return v, f


def test_frame_with_a_roof_box_and_a_spare_wheel(real_models):
    """An SUV's roof box (wide, on the roof) and a spare wheel on its tailgate leave the frame as it was."""
    m = next(mm for mm in real_models.values() if mm.name == "019-SUV")
    frame = estimate_frame(m.vertices, m.faces)
    c = frame.to_canonical(m.vertices)
    top, rear, hw = c[:, 2].max(), c[:, 0].min(), np.abs(c[:, 1]).max()
    roof_box = _box((-0.9, -1.02 * hw, top), (0.6, 1.02 * hw, top + 0.35))  # wider than the body
    spare = _box((rear - 0.25, -0.35, 0.45), (rear, 0.35, 1.15))
    v, f = c, m.faces
    for bv, bf in (roof_box, spare):
        f = np.concatenate([f, bf + len(v)])
        v = np.concatenate([v, bv])
    fr = estimate_frame(frame.to_model(v), f)
    for k in ("front", "left", "up"):
        assert np.allclose(getattr(fr, k), getattr(frame, k), atol=1e-6), k


@pytest.mark.slow
def test_cli_annotate_reports_a_failing_model_and_goes_on(apollo_shared, tmp_path, capsys):
    from vusnet.cli.parts import main

    models = tmp_path / "models"
    models.mkdir()
    (models / "xiandai-suonata.json").write_bytes(
        (apollo_shared / "car_models_json" / "xiandai-suonata.json").read_bytes()
    )
    cube_v = np.array([[x, y, z] for x in (0, 4) for y in (0, 1.8) for z in (0, 1.5)], dtype=float)
    cube_f = [[1, 2, 4], [1, 4, 3], [5, 7, 8], [5, 8, 6], [1, 5, 6], [1, 6, 2], [3, 4, 8], [3, 8, 7], [1, 3, 7],
              [1, 7, 5], [2, 6, 8], [2, 8, 4]]  # fmt: skip
    (models / "a-cube.json").write_text(json.dumps({"car_type": "2x", "vertices": cube_v.tolist(), "faces": cube_f}))
    out = tmp_path / "parts"
    out.mkdir()
    (out / "a-cube.json").write_text("{}")  # stale file of an earlier run
    with pytest.raises(SystemExit) as e:
        main(["annotate", f"models_dir={models}", f"out={out}"])
    assert e.value.code == 1
    text = capsys.readouterr().out
    assert "1/2 models annotated, 1 failed" in text and "a-cube:" in text
    assert not (out / "a-cube.json").exists()
    saved = json.loads((out / "xiandai-suonata.json").read_text())
    assert saved["checks"]["ok"] is True and saved["checks"]["passed"]["symmetric"] is True


def test_trunk_kind_follows_the_body(annotated):
    kinds = {name: info["tailgate"] for name, (m, ann, info, dt) in annotated.items()}
    assert kinds["xiandai-suonata"] is False  # sedan: boot deck behind the rear glass
    assert kinds["019-SUV"] and kinds["benchi-SUR"] and kinds["biaozhi-liangxiang"]


def test_parts_sit_where_they_belong(annotated):
    for name, (m, ann, _info, _dt) in annotated.items():
        R = np.stack([ann.frame["front"], ann.frame["left"], ann.frame["up"]])
        c = m.vertices @ R.T
        c -= [0.5 * (c[:, 0].min() + c[:, 0].max()), 0.0, c[:, 2].min()]
        H = c[:, 2].max()

        def centre(part, c=c, m=m, ann=ann):
            return c[np.unique(m.faces[ann.parts[part].faces])].mean(0)

        assert centre("bonnet")[0] > 0.4 * c[:, 0].max() and centre("bonnet")[2] > 0.45 * H, name
        assert centre("trunk")[0] < 0.6 * c[:, 0].min(), name
        assert centre("door_fl")[1] > 0.7 * c[:, 1].max() and centre("door_fr")[1] < 0.7 * c[:, 1].min(), name
        assert centre("door_fl")[0] > centre("door_bl")[0], name
        # bonnet hinge at its windshield (rear) edge, trunk/tailgate hinge at its roof (upper/front) edge
        off = np.array(
            [
                0.5 * ((m.vertices @ R.T)[:, 0].min() + (m.vertices @ R.T)[:, 0].max()),
                0.0,
                (m.vertices @ R.T)[:, 2].min(),
            ]
        )
        bonnet_h = R @ ann.parts["bonnet"].hinge.origin - off
        trunk_h = R @ ann.parts["trunk"].hinge.origin - off
        assert bonnet_h[0] < centre("bonnet")[0] - 0.2, name
        assert trunk_h[2] > centre("trunk")[2] and trunk_h[0] > centre("trunk")[0], name


def test_checks_catch_wrong_annotations(annotated):
    m, ann, _, _ = annotated["xiandai-suonata"]
    bad = copy.deepcopy(ann)
    h = bad.parts["door_fl"].hinge
    bad.parts["door_fl"].hinge = Hinge(origin=h.origin, direction=-h.direction)  # opens into the car
    r = check_annotation(bad, m.vertices, m.faces)
    assert not r.passed["opens_outward"] and r.passed["mirror"]
    bad = copy.deepcopy(ann)
    bad.parts["door_fl"].hinge = Hinge(
        origin=h.origin + 0.2 * bad.frame["up"] + 0.2 * bad.frame["front"], direction=h.direction
    )
    assert not check_annotation(bad, m.vertices, m.faces).passed["hinge_on_boundary"]
    bad = copy.deepcopy(ann)
    bad.parts["door_fl"], bad.parts["door_fr"] = bad.parts["door_fr"], bad.parts["door_fl"]
    assert not check_annotation(bad, m.vertices, m.faces).passed["mirror"]
    bad = copy.deepcopy(ann)
    bad.parts["headlight_left"], bad.parts["taillight_left"] = bad.parts["taillight_left"], bad.parts["headlight_left"]
    assert not check_annotation(bad, m.vertices, m.faces).passed["lights"]
    bad = copy.deepcopy(ann)
    del bad.parts["bonnet"]
    assert not check_annotation(bad, m.vertices, m.faces).passed["present"]


def test_annotation_is_deterministic(real_models):
    m = next(iter(real_models.values()))
    a, _ = annotate_mesh(m.vertices, m.faces, m.name, m.car_type, seed=0)
    b, _ = annotate_mesh(m.vertices, m.faces, m.name, m.car_type, seed=0)
    assert a.to_json() == b.to_json()


def test_hull_and_boundary_helpers():
    # unit square of two triangles: boundary = 4 outer edges; hull of a cube's samples contains its centre
    faces = np.array([[0, 1, 2], [0, 2, 3]])
    be = boundary_edges(faces, np.array([True, True]))
    assert sorted(map(tuple, be.tolist())) == [(0, 1), (0, 3), (1, 2), (2, 3)]
    rng = np.random.default_rng(0)
    pts = rng.random((20000, 3))
    pts[np.arange(20000), rng.integers(0, 3, 20000)] = rng.integers(0, 2, 20000)  # on the cube's faces
    hull = SilhouetteHull.build(pts, cell=0.05)
    d = hull.depth_inside(np.array([[0.5, 0.5, 0.5], [1.5, 0.5, 0.5]]))
    assert d[0] == pytest.approx(0.5, abs=0.06) and d[1] < 0


@pytest.mark.slow
def test_cli_annotate_check_show(real_models, apollo_shared, tmp_path, capsys):
    from vusnet.cli.parts import main

    f = apollo_shared / "car_models_json" / "xiandai-suonata.json"
    (tmp_path / "xiandai-suonata.override.json").write_text(
        json.dumps({"format": "vusnet-parts-override/1", "parts": {"door_bl": {"angle_range_deg": [0, 50]}}})
    )
    with pytest.raises(SystemExit) as e:
        main(["annotate", f"models_dir={f}", f"out={tmp_path}"])
    assert e.value.code == 0
    saved = json.loads((tmp_path / "xiandai-suonata.json").read_text())
    assert saved["parts"]["door_bl"]["angle_range_deg"] == [0.0, 50.0]
    with pytest.raises(SystemExit) as e:
        main(["check", f"models_dir={f}", f"parts_dir={tmp_path}", "timing=false"])
    assert e.value.code == 0
    assert "1/1 models pass" in capsys.readouterr().out
    with pytest.raises(SystemExit) as e:
        main(["show", f"models_dir={f}", f"parts_dir={tmp_path}", f"out={tmp_path / 's.png'}", "size=96"])
    import cv2

    img = cv2.imread(str(tmp_path / "s.png"))
    assert img is not None and img.shape[1] == 96 * 5
    assert (
        render_sheet(
            [("x", real_models[next(iter(real_models))].vertices, real_models[next(iter(real_models))].faces, None)], 64
        ).shape[1]
        == 64 * 5
    )
