"""mixed_precision: the chosen modules compute in bfloat16 and hand on float32; boxes, proposals and
losses stay float32; checkpoints are the same with it on or off. (That the heads still learn with it:
test_model_vus.py::test_part_and_state_heads_fit_a_fixed_batch.)"""

from __future__ import annotations

import pytest
import torch
from torch import nn

from tests.test_model_vus import light_model, tiny_batch
from vusnet.models.precision import compute_in_bf16_, native_bf16, to_float32


def test_hooked_module_computes_in_bf16_and_returns_float32():
    torch.manual_seed(0)
    conv = nn.Conv2d(3, 8, 3)
    plain = nn.Conv2d(3, 8, 3)
    plain.load_state_dict(conv.state_dict())
    seen: list[torch.dtype] = []
    conv.register_forward_hook(lambda m, a, out: seen.append(out.dtype))  # first: sees the raw output; returns None
    compute_in_bf16_([conv], "bf16")
    x = torch.randn(2, 3, 16, 16)
    out = conv(x)
    assert seen == [torch.bfloat16] and out.dtype == torch.float32
    ref = plain(x)
    err = float((out - ref).abs().max().detach())
    assert 0 < err < 0.05 * float(ref.abs().max())  # rounded as bfloat16 is, not something else
    assert not torch.is_autocast_enabled("cpu")  # autocast does not leak past the module
    out.sum().backward()
    assert conv.weight.grad is not None and conv.weight.grad.dtype == torch.float32
    assert set(conv.state_dict()) == set(plain.state_dict())


def test_the_config_check_knows_the_same_modes():
    from vusnet.config_checks import TRAIN_CHECKS
    from vusnet.models.precision import MIXED_PRECISION_MODES

    check = dict(TRAIN_CHECKS)["model.model.mixed_precision"]
    assert all(check(m) is None for m in MIXED_PRECISION_MODES) and check("fp16") is not None


def test_off_installs_nothing_and_a_bad_mode_names_the_option():
    conv = nn.Conv2d(3, 8, 3)
    compute_in_bf16_([conv], "off")
    assert not conv._forward_hooks and not conv._forward_pre_hooks
    with pytest.raises(ValueError, match="model.mixed_precision.*'fp8'"):
        compute_in_bf16_([conv], "fp8")


def test_auto_follows_the_device_and_leaves_ints_alone():
    lin = nn.Linear(4, 4)
    compute_in_bf16_([lin], "auto")
    y = lin(torch.randn(3, 4))
    assert y.dtype == torch.float32
    emb = nn.Embedding(10, 4)
    compute_in_bf16_([emb], "bf16")
    assert emb(torch.tensor([1, 2])).dtype == torch.float32  # integer input: no autocast entered
    assert to_float32({"a": [torch.ones(1, dtype=torch.bfloat16)], "b": 3})["a"][0].dtype == torch.float32
    assert isinstance(native_bf16("cpu"), bool) and native_bf16("meta") is False


def test_detector_keeps_geometry_and_losses_float32_and_loads_the_same_weights():
    model = light_model(mixed_precision="bf16").train()
    reference = light_model()
    assert set(model.state_dict()) == set(reference.state_dict())
    reference.load_state_dict(model.state_dict())
    images, targets = tiny_batch()
    seen: dict[str, torch.dtype] = {}

    def record(name, pick):
        def hook(module, args, out) -> None:  # returns None: the output is left as it is
            seen.setdefault(name, pick(out).dtype)

        return hook

    model.rpn.register_forward_hook(record("proposals", lambda out: out[0][0]))
    model.roi_heads.box_predictor.register_forward_hook(record("deltas", lambda out: out[1]))
    model.roi_heads.box_head.fc6.register_forward_hook(record("fc6", lambda out: out))
    model.backbone.main.body.conv1.register_forward_hook(record("conv1", lambda out: out))
    losses = model(images, targets)
    assert seen == {
        "conv1": torch.bfloat16,
        "fc6": torch.bfloat16,
        "proposals": torch.float32,
        "deltas": torch.float32,
    }
    assert all(v.dtype == torch.float32 and torch.isfinite(v) for v in losses.values())
    sum(losses.values()).backward()
    ref_losses = reference(images, [dict(t) for t in targets])
    for k, v in losses.items():  # the same network within bfloat16's rounding
        assert abs(float(v) - float(ref_losses[k])) <= 0.1 * abs(float(ref_losses[k])) + 0.05, k
    model.eval()
    with torch.no_grad():
        out = model(images)
    for r in out:
        assert all(v.dtype in (torch.float32, torch.int64) for v in r.values())


def test_the_cpu_default_asks_for_it_and_the_paper_configs_do_not():
    from tests.test_faults_config import _compose

    assert _compose("train", []).model.model.mixed_precision == "auto"
    assert _compose("train", ["model=vus"]).model.model.mixed_precision == "off"
    assert light_model().bf16_modules()[0] is not None
    assert not any(m._forward_pre_hooks for m in light_model().bf16_modules())


def test_switching_it_off_gives_the_float32_network_exactly():
    # vusnet-export switches a checkpoint's network to float32 before tracing it.
    images, _ = tiny_batch()
    mixed = light_model(mixed_precision="bf16", box_score_thresh=0.0).eval()
    plain = light_model(box_score_thresh=0.0).eval()
    plain.load_state_dict(mixed.state_dict())
    with torch.no_grad():
        before = mixed(images)[0]["scores"]
        mixed.set_mixed_precision("off")
        after, reference = mixed(images)[0]["scores"], plain(images)[0]["scores"]
    assert not any(m._forward_pre_hooks or m._forward_hooks for m in mixed.bf16_modules())
    torch.testing.assert_close(after, reference, rtol=0, atol=0)
    assert before.shape != reference.shape or not torch.equal(before, reference)


def test_the_training_benchmark_compares_the_two_on_a_config_network(tmp_path):
    import json
    import math

    from vusnet.bench.train import main

    out = tmp_path / "p.json"
    result = main(["mixed_precision=bf16", "width=128", "steps=2", "warmup=0", f"out={out}"])
    assert result["config"]["model"] == "vus_cpu" and len(result["step_ms"]["mixed"]) == 2
    assert result["speedup"] > 0 and json.loads(out.read_text())["speedup"] == result["speedup"]
    last = result["last_losses"]
    assert set(last["float32"]) == set(last["mixed"]) and all(math.isfinite(v) for v in last["mixed"].values())
