"""What a trainable plugin hands to ``tocd-bench train`` (:mod:`tocd_bench.train`)."""

from __future__ import annotations

import abc
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    import torch

    from tocd_bench.data.dataset import Dataset


class Trainable(abc.ABC):
    """What a plugin hands to the trainer: a model, its meta, and batch -> loss.

    ``kind`` and ``plugin`` name the plugin whose checkpoints these are (filled in by
    the trainer from the config).
    """

    kind: str = ""
    plugin: str = ""

    @abc.abstractmethod
    def model(self) -> torch.nn.Module:
        """A freshly initialised model (the trainer seeds torch before calling this)."""

    @abc.abstractmethod
    def meta(self) -> dict[str, Any]:
        """What the weights mean (sizes, input shape, label definitions): saved in every
        checkpoint and compared on loading."""

    def check(self, dataset: Dataset) -> None:  # noqa: B027 - optional hook
        """Raise a one-line ``ValueError`` if ``dataset`` cannot train this model."""

    #: per-slot fields :meth:`select` reads; empty: every training slot is used
    select_fields: tuple[str, ...] = ()

    def select(self, fields: dict[str, np.ndarray], rng: np.random.Generator) -> np.ndarray:
        """Which slots of one training episode to train on: ``[n]`` bool from its
        :attr:`select_fields` arrays (e.g. thinning out standstill), drawing from ``rng``."""
        raise NotImplementedError

    @abc.abstractmethod
    def loss(self, model: torch.nn.Module, batch: dict[str, np.ndarray]) -> dict[str, Any]:
        """Scalar loss tensors for a batch of :meth:`Dataset.batches`; ``total`` is
        minimised, the other terms are logged."""

    def acting(self, meta: dict[str, Any], state: dict[str, Any]
               ) -> tuple[dict[str, Any], dict[str, Any]]:
        """The meta and weights an installed checkpoint keeps (``train.install``): by
        default all of them; a model with parts only training reads (auxiliary heads)
        leaves those out."""
        return meta, state

    def companions(self, meta: dict[str, Any], state: dict[str, Any]
                   ) -> dict[str, tuple[str, dict[str, Any], dict[str, Any]]]:
        """The other plugins a joint training trains (a codec trained with its agent): kind
        -> ``(plugin, meta, weights)`` of the checkpoint each installs; none by default."""
        return {}


class LatentTraining(abc.ABC):
    """A latent codec's part of the joint training with its agent (``Codec.latent_training``):
    the codec's network, and frames -> the latent the edge hands the agent, through the
    channel. The agent's :class:`Trainable` holds it and adds the agent's loss; the codec's
    weights install as the agent's companion checkpoint (:meth:`Trainable.companions`).

    ``plugin`` names the codec whose checkpoint its part becomes.
    """

    plugin: str = ""

    @abc.abstractmethod
    def model(self) -> torch.nn.Module:
        """The codec's network, freshly initialised (or warm-started as its config says)."""

    @abc.abstractmethod
    def meta(self) -> dict[str, Any]:
        """What the codec's weights mean: the meta of its checkpoint."""

    @abc.abstractmethod
    def latent_shape(self) -> tuple[int, int, int]:
        """``(channels, height, width)`` of the latent map the agent reads [cells]."""

    def check(self, dataset: Dataset) -> None:  # noqa: B027 - optional hook
        """Raise a one-line ``ValueError`` if ``dataset``'s frames cannot train the codec."""

    @abc.abstractmethod
    def draw(self) -> Any:
        """The link's conditions for one training batch (e.g. SNR, symbols sent), drawn from
        torch's RNG, which a resumed run restores."""

    @abc.abstractmethod
    def validation(self) -> dict[str, Any]:
        """Fixed conditions validation runs at, by name (``"0dB"`` ...)."""

    @abc.abstractmethod
    def latents(self, model: torch.nn.Module, images: torch.Tensor, condition: Any
                ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """Frames ``[B, 3, H, W]`` uint8 -> the agent's input ``[B, C, h, w]`` float32 (a
        sample while ``model.training``, the edge's estimate otherwise), differentiable
        through the channel, and the codec's loss terms: ``penalty`` is added to the
        agent's total, the others are logged."""
