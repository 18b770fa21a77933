"""LightningModules of vusnet."""

from vusnet.lit.module import VUSLitModule

__all__ = ["VUSLitModule"]
