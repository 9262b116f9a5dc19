"""What an agent on TCP's network shares: its checkpoint, the version naming it, the
settings checked before any episode, and the parts loaded on first use."""

from __future__ import annotations

from pathlib import Path
from typing import Any, ClassVar

from tocd_bench.contract import Agent

from .config import TgcpConfig
from .controller import TrajectoryController


class TcpAgent(Agent):
    """Base of the agents that run a TCP network (``tgcp``, ``dtcp``).

    ``shipped`` is the checkpoint used when ``agent.checkpoint`` is null; ``release`` the
    plugin's own version, which :meth:`version` joins with the checkpoint's hash (other
    weights, other results).
    """

    shipped: ClassVar[Path]
    release: ClassVar[str]

    def __init__(self, cfg: TgcpConfig) -> None:
        super().__init__(cfg)
        if not 0.5 <= cfg.lambda_c <= 1.0:
            raise ValueError(f"agent.lambda_c must be in [0.5, 1], got {cfg.lambda_c}")
        if cfg.action_estimate not in ("mean", "mode"):
            raise ValueError(f"agent.action_estimate must be mean or mode, got "
                             f"{cfg.action_estimate!r}")
        self._net: Any = None
        self._acting: Any = None  # what act runs: the net, traced and optimised or eager
        self._controller: TrajectoryController | None = None
        self.last_output: dict[str, Any] = {}

    @property
    def checkpoint_path(self) -> Path:
        return Path(self.cfg.checkpoint) if self.cfg.checkpoint else self.shipped

    def version(self) -> str:
        from tocd_bench.train import checkpoint

        return f"{self.release}+{checkpoint.digest(self.checkpoint_path)}"
