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


@pytest.mark.slow
def test_checks_pass_on_real_models(annotated):
    for name, (m, ann, _info, dt) in annotated.items():
        r = check_annotation(ann, m.vertices, m.faces)
        assert r.ok, (name, r.problems)
        assert dt <= 2.0, (name, dt)
        assert set(ann.parts) >= {"bonnet", "trunk", "door_fl", "door_fr", "headlight_left", "taillight_right"}
        # the document validates as a file would
        parse_parts(json.loads(json.dumps(ann.to_json())), name, len(m.faces))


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
        main(["check", f"models_dir={f}", f"parts_dir={tmp_path}"])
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
