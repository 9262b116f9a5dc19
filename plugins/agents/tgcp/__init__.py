"""TGCP (TCP, Wu et al. 2022): the paper's image agent, on TCP's shared machinery
(:mod:`.._tcp`: configs, network, controller, behaviour cloning).

- :mod:`.agent`: the registered ``tgcp`` agent (checkpoint, controller, fusion per slot);
- ``checkpoints/``: the shipped weights and their recipe.
"""

from .._tcp.config import TgcpConfig, TgcpLossWeights, TgcpNetConfig
from .agent import TgcpAgent

__all__ = ["TgcpAgent", "TgcpConfig", "TgcpLossWeights", "TgcpNetConfig"]
