"""Run start-up shared by the commands: the config printed as a tree, loggers with their optional extras.

``extras.print_config`` (conf/train.yaml) prints the composed config, one branch per config group, as the
run starts; :func:`instantiate_loggers` builds ``cfg.logger`` and names the extra to install when a
logger's package is missing (``logger=mlflow`` needs ``pip install 'vusnet[mlflow]'``).
"""

from __future__ import annotations

import importlib.util
import sys
from typing import TextIO

from omegaconf import DictConfig, OmegaConf

#: Branches printed first, in this order; the other keys follow in the config's order.
TREE_ORDER = ("data", "augment", "model", "callbacks", "logger", "trainer", "paths", "extras")

#: Logger class -> (module it needs, the vusnet extra that installs it).
LOGGER_EXTRAS = {
    "lightning.pytorch.loggers.MLFlowLogger": ("mlflow", "mlflow"),
    "lightning.pytorch.loggers.WandbLogger": ("wandb", "wandb"),
    "lightning.pytorch.loggers.TensorBoardLogger": ("tensorboard", None),
}


class MissingExtraError(ImportError):
    """A configured component needs a package that is not installed."""


def config_tree(cfg: DictConfig, resolve: bool = True) -> str:
    """The config as a text tree: one branch per top-level key, its YAML below it."""
    keys = [k for k in TREE_ORDER if k in cfg] + [k for k in cfg if k not in TREE_ORDER]
    lines = ["CONFIG"]
    for n, key in enumerate(keys):
        last = n == len(keys) - 1
        node = OmegaConf.select(cfg, str(key), throw_on_resolution_failure=False)
        if OmegaConf.is_config(node):
            try:
                body = OmegaConf.to_yaml(node, resolve=resolve)
            except Exception:  # noqa: BLE001 - an interpolation that needs a running job: show it unresolved
                body = OmegaConf.to_yaml(node, resolve=False)
            lines.append(("└── " if last else "├── ") + str(key))
            pad = "    " if last else "│   "
            lines += [pad + row for row in body.rstrip("\n").splitlines()]
        else:
            lines.append(("└── " if last else "├── ") + f"{key}: {node}")
    return "\n".join(lines)


def print_config(cfg: DictConfig, file: TextIO | None = None) -> None:
    """Print :func:`config_tree` when ``cfg.extras.print_config`` is set."""
    if OmegaConf.select(cfg, "extras.print_config", default=False):
        print(config_tree(cfg), file=file or sys.stdout, flush=True)


def check_extras(node: DictConfig, where: str) -> None:
    """Raise :class:`MissingExtraError` naming the extra when ``node``'s ``_target_`` needs a missing package."""
    target = node.get("_target_")
    if target not in LOGGER_EXTRAS:
        return
    module, extra = LOGGER_EXTRAS[target]
    if importlib.util.find_spec(module) is None:
        how = f"pip install 'vusnet[{extra}]'" if extra else f"pip install {module}"
        raise MissingExtraError(f"{where}: {target} needs the '{module}' package, which is not installed ({how})")


def instantiate_loggers(group: DictConfig | None) -> list:
    """The loggers of ``cfg.logger`` (``{name: {_target_: ...}}``), each checked by :func:`check_extras`."""
    from hydra.utils import instantiate

    if not group:
        return []
    loggers = []
    for name, node in group.items():
        if node is None or "_target_" not in node:
            continue
        check_extras(node, f"logger.{name}")
        loggers.append(instantiate(node))
    return loggers
