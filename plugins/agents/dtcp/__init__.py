"""DTCP, the paper's delay-aware trajectory-guided control prediction, built on TGCP's
packages; trained jointly with the ``jscc_vib`` codec it drives from.

- :mod:`.config`: the agent's config (TGCP's, the paper's lambda_c, the delay rule);
- :mod:`.rules`: which predicted step each branch contributes for a delay, the fusion, and
  the paper's DTCP-1..5;
- :mod:`.network`: DtcpNet, TGCP's heads on the JSCC-VIB latent map;
- :mod:`.agent`: the registered ``dtcp`` agent (delay, per-step commands, fusion);
- :mod:`.training`: the joint training of the codec and the agent (paper Algorithm 1).
"""

from .agent import DtcpAgent
from .config import DtcpConfig

__all__ = ["DtcpAgent", "DtcpConfig"]
