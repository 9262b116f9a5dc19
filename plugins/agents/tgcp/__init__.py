"""TGCP (TCP, Wu et al. 2022): the paper's image agent, one concept a module.

- :mod:`.config`: the agent's, the network's and the loss's dataclass configs (torch-free);
- :mod:`.network`: TgcpNet, its Beta action head and TCP's loss (tensors in, tensors out);
- :mod:`.controller`: the waypoint controller and TCP's branch fusion;
- :mod:`.agent`: the registered ``tgcp`` agent (checkpoint, controller, fusion per slot);
- :mod:`.training`: behaviour cloning labels and loss for ``tocd-bench train agent=tgcp``;
- ``checkpoints/``: the shipped weights and their recipe.
"""

from .agent import TgcpAgent
from .config import TgcpConfig, TgcpLossWeights, TgcpNetConfig

__all__ = ["TgcpAgent", "TgcpConfig", "TgcpLossWeights", "TgcpNetConfig"]
