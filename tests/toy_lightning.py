"""A toy LightningModule and a fit that writes checkpoints through vusnet.checkpoints (fault tests)."""

from __future__ import annotations

from pathlib import Path

import lightning as L
import torch
from lightning.pytorch.callbacks import ModelCheckpoint

from vusnet.checkpoints import AtomicCheckpointIO


class ToyModule(L.LightningModule):
    def __init__(self, width: int = 4):
        super().__init__()
        self.save_hyperparameters()
        self.layer = torch.nn.Linear(width, 1)

    def training_step(self, batch, index):
        return self.layer(batch).pow(2).mean()

    def configure_optimizers(self):
        return torch.optim.SGD(self.parameters(), lr=0.1, momentum=0.9)


def toy_fit(ckpt_dir: Path, max_steps: int = 3, callbacks=(), **trainer_kw) -> L.Trainer:
    """Fit :class:`ToyModule` for ``max_steps`` steps, ``last.ckpt`` every step into ``ckpt_dir``."""
    torch.manual_seed(0)
    loader = torch.utils.data.DataLoader(torch.randn(64, 4), batch_size=2)
    trainer = L.Trainer(
        max_steps=max_steps,
        logger=False,
        enable_progress_bar=False,
        enable_model_summary=False,
        plugins=[AtomicCheckpointIO()],
        callbacks=[
            ModelCheckpoint(
                dirpath=ckpt_dir, every_n_train_steps=1, save_top_k=0, save_last=True, enable_version_counter=False
            ),
            *callbacks,
        ],
        **trainer_kw,
    )
    trainer.fit(ToyModule(), loader)
    return trainer
