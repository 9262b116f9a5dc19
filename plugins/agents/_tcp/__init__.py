"""TCP's machinery (Wu et al. 2022), shared by the agents built on it (``tgcp``, ``dtcp``).

- :mod:`.config`: the agent's, the network's and the loss's dataclass configs (torch-free);
- :mod:`.network`: TgcpNet, its Beta action head and TCP's loss (tensors in, tensors out);
- :mod:`.controller`: the waypoint controller and TCP's branch fusion;
- :mod:`.training`: behaviour cloning labels and loss (``tocd-bench train agent=tgcp``).
"""
