"""Procedural car models: ApolloCar3D statistics and frame, parts and hinges by construction."""

import numpy as np
import pytest

from augment.camera import model_to_camera, rotate_about_hinge
from augment.parts import parse_parts
from augment.vocab import MOVABLE_PARTS, PART_NAMES
from datamodules.apollocar3d import load_car_model, load_car_poses, save_car_model
from datamodules.synthetic.cars import BODY_KINDS, CAR_TYPE, make_car


@pytest.fixture(scope="module")
def cars():
    rng = np.random.default_rng(0)
    return {k: make_car(k, rng, f"synth-{k}") for k in BODY_KINDS}


def test_model_statistics_like_apollocar3d(cars, tmp_path):
    for kind, car in cars.items():
        V, F = car.model.vertices, car.model.faces
        size = V.max(0) - V.min(0)
        assert 3000 <= len(V) <= 6000, (kind, len(V))
        assert 4500 <= len(F) <= 6000, (kind, len(F))
        assert 3.8 <= size[2] <= 5.2 and 1.6 <= size[0] <= 2.05 and 1.3 <= size[1] <= 1.85, (kind, size)
        assert np.allclose(V.min(0) + V.max(0), 0, atol=1e-9)  # centred like the real models
        assert car.model.car_type == CAR_TYPE[kind]
        path = tmp_path / f"{kind}.json"
        save_car_model(car.model, path)
        back = load_car_model(path)  # 1-based faces in the file
        assert np.array_equal(back.faces, F) and np.allclose(back.vertices, V, atol=1e-6)


def test_all_ten_parts_disjoint_and_valid(cars):
    for car in cars.values():
        ann = parse_parts(car.parts.to_json(), "generated", num_faces=len(car.model.faces))
        assert set(ann.parts) == set(PART_NAMES)
        labels = ann.face_labels(len(car.model.faces))
        assert (labels >= 0).sum() == sum(len(p.faces) for p in ann.parts.values())


def test_left_parts_are_on_the_cars_left_and_lights_front_rear(cars):
    for car in cars.values():
        V, F = car.model.vertices, car.model.faces
        c = {n: V[F[p.faces]].mean(axis=(0, 1)) for n, p in car.parts.parts.items()}
        # car's left is -x, front is +z, up is -y
        assert c["door_fl"][0] < -0.5 and c["door_fr"][0] > 0.5
        assert c["door_fl"][2] > c["door_bl"][2]
        assert c["headlight_left"][0] < 0 < c["headlight_right"][0]
        assert c["headlight_left"][2] > 1.5 and c["taillight_left"][2] < -1.5
        assert c["bonnet"][2] > 0.8 and c["trunk"][2] < -0.8 and c["bonnet"][1] < 0


def test_hinges_open_parts_outwards_and_cut_lines_exist(cars):
    for car in cars.values():
        V, F = car.model.vertices, car.model.faces
        for name in MOVABLE_PARTS:
            p = car.parts.parts[name]
            idx = np.unique(F[p.faces])
            # the part owns its vertices: no body face shares them (the cut line)
            others = np.delete(np.arange(len(F)), p.faces)
            assert not np.isin(idx, F[others]).any(), name
            before = V[idx].mean(0)
            after = rotate_about_hinge(V[idx], p.hinge.origin, p.hinge.direction, np.deg2rad(40)).mean(0)
            move = after - before
            if name.startswith("door"):
                side = -1 if name.endswith("l") else 1
                assert move[0] * side > 0.1, name
            else:
                assert move[1] < -0.05, name  # lifts (model y is down)


def test_real_pose_puts_synthetic_car_upright(cars, apollo_shared):
    """The synthetic model frame matches the real one: posed with a real pose, wheels are lowest in camera y
    along the road's down direction, like the real model posed the same way."""
    pose_file = sorted((apollo_shared / "car_poses").glob("*.json"))[0]
    pose = load_car_poses(pose_file)[0].pose
    real = load_car_model(apollo_shared / "car_models_json" / "biaozhi-liangxiang.json")
    for model in (real, cars["sedan"].model):
        Pc = model_to_camera(model.vertices, pose)
        top = Pc[model.vertices[:, 1] < model.vertices[:, 1].min() + 0.05, 1].mean()
        bottom = Pc[model.vertices[:, 1] > model.vertices[:, 1].max() - 0.05, 1].mean()
        assert bottom - top > 1.2  # camera y is down
