"""DDP evaluation: each rank evaluates its share of the split once; the merged metrics are one process's."""

from __future__ import annotations

import functools
import json
import warnings
from pathlib import Path

import lightning as L
import pytest
import torch

from datamodules.datamodule import EVAL_PADDING, EvalDataset, ShardSampler, VUSDataModule
from vusnet.lit import VUSLitModule
from vusnet.models.toy import toy_batch

MODEL = {
    "backbone": "resnet18",  # a random MobileNetV3 scores every RoI alike (ties make AP order-dependent)
    "backbones": "single_trainable",
    "norm": "bn",
    "min_size": 128,
    "max_size": 160,
    "rpn_pre_nms_top_n_test": 50,
    "rpn_post_nms_top_n_test": 20,
    "box_score_thresh": 0.0,
    "box_detections_per_img": 10,
}
NUM_IMAGES = 5  # odd: the ranks get 3 and 2 images


def test_shards_cover_every_index_once():
    for length, world in ((5, 2), (7, 3), (4, 4), (1, 2), (0, 2)):
        samplers = [ShardSampler(length, world, r) for r in range(world)]
        real = [i for s in samplers for i in s if i < length]
        assert sorted(real) == list(range(length)), (length, world)
        per_rank = -(-length // world)
        assert [len(list(s)) for s in samplers] == [len(s) for s in samplers] == [per_rank] * world
        for s in samplers:  # padding indices stand for images of the split, beyond its length
            assert all(length <= i < 2 * length for i in s if i >= length)
    assert list(ShardSampler(3)) == [0, 1, 2]  # no process group: the whole split, no padding
    assert list(ShardSampler(1, 2, 1)) == [1]  # the second rank re-reads image 0 as padding


def test_padding_samples_are_marked_and_not_evaluated():
    ds = EvalDataset(ToyImages())
    image, target = ds[NUM_IMAGES + 1]
    ref_image, ref_target = ToyImages()[1]
    assert torch.equal(image, ref_image) and target[EVAL_PADDING] is True and EVAL_PADDING not in ref_target
    assert EVAL_PADDING not in ds[1][1]


class ToyImages(torch.utils.data.Dataset):
    def __len__(self) -> int:
        return NUM_IMAGES

    def __getitem__(self, i: int):
        images, targets = toy_batch(1, 128, 160, seed=100 + i)
        return images[0], targets[0]


class RecordingModule(VUSLitModule):
    """Writes, per rank, which images it evaluated before the evaluators are merged."""

    record_dir: str = ""

    def _gather(self, evaluator) -> None:
        path = Path(self.record_dir) / f"rank{self.global_rank}.json"
        path.write_text(json.dumps({"images": len(evaluator.images)}))
        super()._gather(evaluator)


def _module(record_dir: Path) -> RecordingModule:
    torch.manual_seed(0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        lit = RecordingModule(model=MODEL, warmup_iters=0, train_image_every_n_steps=0, val_images=0)
    lit.record_dir = str(record_dir)
    return lit


def _validate(lit, devices: int, root: Path) -> dict:
    # one image per batch: each image's forward is then the same computation in both runs (batching
    # other images together changes float32 rounding at the 1e-8 level)
    dm = VUSDataModule(val=functools.partial(ToyImages), eval_batch_size=1)
    trainer = L.Trainer(
        accelerator="cpu",
        devices=devices,
        strategy="ddp_spawn" if devices > 1 else "auto",
        use_distributed_sampler=False,  # as conf/trainer: the datamodule's samplers shard by rank
        logger=False,
        enable_checkpointing=False,
        enable_progress_bar=False,
        enable_model_summary=False,
        default_root_dir=root,
    )
    (result,) = trainer.validate(lit, datamodule=dm)
    return result


@pytest.mark.slow
def test_two_gloo_processes_give_the_single_process_metrics(tmp_path, monkeypatch):
    single_dir, ddp_dir = tmp_path / "single", tmp_path / "ddp"
    single_dir.mkdir()
    ddp_dir.mkdir()
    # One intra-op thread in every process (the spawned ones read OMP_NUM_THREADS when torch starts; Lightning
    # leaves it alone when it is set): the same convolutions then round alike, whatever the core count (with 2
    # threads in the single process and 1 in each DDP process, box coordinates differ at 1e-8 on some CPUs).
    monkeypatch.setenv("OMP_NUM_THREADS", "1")
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        single = _validate(_module(single_dir), 1, tmp_path)
        ddp = _validate(_module(ddp_dir), 2, tmp_path)
    finally:
        torch.set_num_threads(threads)
    assert json.loads((single_dir / "rank0.json").read_text())["images"] == NUM_IMAGES
    per_rank = [json.loads((ddp_dir / f"rank{r}.json").read_text())["images"] for r in (0, 1)]
    assert per_rank == [3, 2]  # each image once, on one rank
    assert set(single) == set(ddp) and "val/bbox_map" in single and "val/state_match" in single
    for key, value in single.items():
        assert ddp[key] == pytest.approx(value, abs=1e-9, nan_ok=True), key
    assert any(v > 0 for k, v in single.items() if k.endswith("max_iou"))  # not a comparison of zeros
