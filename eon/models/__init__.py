"""The detector families, one folder each, and the one table that names them.

    eon/stages/           the paper's stages every family plugs in (seeds, suspension,
                          orientation, proposal head, resumption, post-processing, box and seed losses)
    eon/models/backbones  the backbone configs the families share
    eon/models/votenet/   VoteNet, EON-VoteNet and the paper's ablations (ablations/)
    eon/models/group_free/  Group-Free-3D (Liu et al.) and EON-Liu et al.
    eon/models/pointrcnn/   PointRCNN and EON-PointRCNN

Each family folder has ``config.py`` (its model and loss dataclasses), its own stages, ``loss.py``
and ``graph.py`` (``build_<family>`` and ``build_<family>_loss``). A new family is a folder like
these and one row in `FAMILIES`. A module whose parameters train at a scaled learning rate says
so with a class attribute ``lr_group = "decoder"`` (`eon.train.trainer.make_optimizer`), so the
trainer needs no family's import.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from eon.models.group_free.config import GROUP_FREE_DETECTORS, GroupFreeConfig, GroupFreeLossConfig
from eon.models.group_free.graph import build_group_free, build_group_free_loss
from eon.models.pointrcnn.config import POINTRCNN_DETECTORS, PointRCNNConfig, PointRCNNLossConfig
from eon.models.pointrcnn.graph import build_pointrcnn, build_pointrcnn_loss
from eon.models.votenet.config import VOTENET_DETECTORS, VoteNetConfig, VoteNetLossConfig
from eon.models.votenet.graph import build_votenet, build_votenet_loss


@dataclass(frozen=True)
class Family:
    """One detector family: the ``model.detector`` names it builds, the dataclasses of the config's
    ``model`` and ``loss`` sections, and its builders ``build(model config, mean sizes [C,3]) ->
    graph`` and ``build_loss(model config, loss config, graph) -> loss module``."""

    detectors: tuple[str, ...]
    config: type
    loss_config: type
    build: Callable
    build_loss: Callable


FAMILIES = {
    "votenet": Family(VOTENET_DETECTORS, VoteNetConfig, VoteNetLossConfig, build_votenet, build_votenet_loss),
    "group_free": Family(GROUP_FREE_DETECTORS, GroupFreeConfig, GroupFreeLossConfig, build_group_free,
                         build_group_free_loss),
    "pointrcnn": Family(POINTRCNN_DETECTORS, PointRCNNConfig, PointRCNNLossConfig, build_pointrcnn,
                        build_pointrcnn_loss),
}
DEFAULT_FAMILY = "votenet"  # a config without model.detector builds the VoteNet family's default


def family_name(detector: str) -> str:
    """The `FAMILIES` key of a ``model.detector`` name; an unknown name is an error listing the known ones."""
    for name, family in FAMILIES.items():
        if detector in family.detectors:
            return name
    known = ", ".join(d for family in FAMILIES.values() for d in family.detectors)
    raise ValueError(f"model.detector {detector!r} is not one of the known detectors: {known}")
