"""The paper's three training stages as experiments: pretrain_main -> pretrain_aux -> vus.

Each stage's config composes, builds its network, and the vus stage's two frozen backbones are read
from the checkpoints of the two pre-training stages (Lightning checkpoints of this project).
"""

from __future__ import annotations

import pytest
import torch
from hydra import compose, initialize_config_dir
from hydra.utils import instantiate
from omegaconf import OmegaConf

import vusnet.cli.train  # noqa: F401  (registers ${scaled:...})
from vusnet.paths import CONF_DIR

# Small networks: the stages' structure is what is checked, not their size.
SMALL = ["model.model.backbone=mobilenet_v3", "model.model.min_size=64", "model.model.max_size=80"]


def _compose(overrides: list[str]):
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        return compose(config_name="train", overrides=overrides)


def _lit(cfg):
    with pytest.warns(UserWarning, match="randomly initialised"):
        return instantiate(cfg.model)


def _save_stage(lit, path):
    torch.save({"state_dict": lit.state_dict(), "epoch": 1, "global_step": 10}, path)
    return path


def test_pretraining_stages_feed_the_vus_stage(tmp_path):
    main_cfg = _compose(["experiment=pretrain_main", *SMALL])
    assert main_cfg.augment.edit is None or OmegaConf.select(main_cfg, "augment.edit.p_edit") in (None, 0, 0.0)
    assert (main_cfg.model.model.backbones, main_cfg.model.model.part_head, main_cfg.model.model.state_head) == (
        "single_trainable",
        False,
        "none",
    )
    aux_cfg = _compose(["experiment=pretrain_aux", "data.root=/nonexistent/coco", *SMALL])
    assert aux_cfg.data.train._target_.endswith("coco_set") and aux_cfg.model.model.num_classes == 81

    torch.manual_seed(0)
    main = _lit(main_cfg)
    torch.manual_seed(1)
    aux = _lit(aux_cfg)
    main_ckpt = _save_stage(main, tmp_path / "pretrain_main.ckpt")
    aux_ckpt = _save_stage(aux, tmp_path / "pretrain_aux.ckpt")

    with pytest.raises(Exception, match="VUS_MAIN_WEIGHTS"):
        OmegaConf.to_container(_compose(["experiment=vus", *SMALL]).model, resolve=True)
    vus_cfg = _compose(
        ["experiment=vus", *SMALL, f"model.model.main_weights={main_ckpt}", f"model.model.aux_weights={aux_ckpt}"]
    )
    vus = instantiate(vus_cfg.model)
    assert vus_cfg.model.model.backbones == "two_frozen"
    for name, src in (("main", main), ("aux", aux)):
        own = getattr(vus.model.backbone, name).state_dict()
        ref = src.model.backbone.main.state_dict()
        for k, v in ref.items():
            assert torch.equal(own[k], v), f"{name} backbone {k} not read from its stage"
        assert not any(p.requires_grad for p in getattr(vus.model.backbone, name).body.parameters())
    # The two stages' backbones differ, so each was read from its own file.
    k = next(iter(main.model.backbone.main.state_dict()))
    assert not torch.equal(vus.model.backbone.main.state_dict()[k], vus.model.backbone.aux.state_dict()[k])
