"""DTCP's config (``agent.*``): TGCP's, plus the delay rule. Torch-free."""

from __future__ import annotations

from dataclasses import dataclass

from .._tcp.config import TgcpConfig


@dataclass
class DtcpConfig(TgcpConfig):
    """DTCP agent: TGCP's network sizes, controller and training settings, the paper's
    fusion weight and its delay rule (:mod:`.rules`)."""

    # the paper's lambda_c: weight of the trajectory branch when turning, of the control
    # branch otherwise (TCP's own fusion weights them the other way round)
    lambda_c: float = 0.7
    # predicted commands when turning and the delay is >= delta_t [slots]; .inf: never
    delta_t: float = 10.0
    predict_straight: bool = False  # predicted commands going straight too (DTCP-5)
    # training's warm start (recorded in the recipe): a TGCP checkpoint for everything but
    # the front end (the codec's own: codec.init); null: from scratch
    init_tgcp: str | None = None

    def validate_rule(self) -> None:
        if not self.delta_t >= 0:  # .inf passes, NaN does not
            raise ValueError(f"agent.delta_t must be >= 0 slots (or .inf: never predict), got "
                             f"{self.delta_t}")
