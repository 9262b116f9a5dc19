"""DTCP, the paper's delay-aware trajectory-guided control prediction (work in progress:
the command rule; the network, the JSCC-VIB pairing and training come next)."""
