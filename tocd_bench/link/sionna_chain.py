"""The bit-true 5G NR chain, built from Sionna blocks (imported here, lazily).

CRC24B attach -> LDPC5GEncoder (rate matching and 38.212 output interleaver) ->
Mapper("qam") | channel | Demapper("app", "qam") with the per-symbol post-ZF noise
variance -> LDPC5GDecoder (boxplus-phi BP, fixed iterations, hard output) -> CRC check.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

import numpy as np

from tocd_bench.link import CRC_BITS


@contextmanager
def torch_threads(n: int) -> Iterator[None]:
    """Run torch ops on ``n`` intra-op threads (0: leave as is), restoring the setting."""
    import torch

    before = torch.get_num_threads()
    if n:
        torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(before)


class SionnaChain:
    """Encoder and decoder halves of one (k, n, m) configuration.

    Parameters
    ----------
    code_k, code_n : int
        Information bits (CRC included) and coded bits per block.
    bits_per_symbol : int
        QAM order m.
    num_iter : int
        BP iterations.
    crc : str
        Sionna CRC polynomial name, e.g. ``"CRC24B"``.
    threads : int
        torch intra-op threads while coding (0: torch's setting).
    """

    def __init__(
        self, code_k: int, code_n: int, bits_per_symbol: int, num_iter: int, crc: str, threads: int
    ) -> None:
        import torch
        from sionna.phy.fec.crc import CRCDecoder, CRCEncoder
        from sionna.phy.fec.ldpc import LDPC5GDecoder, LDPC5GEncoder
        from sionna.phy.mapping import Demapper, Mapper

        self.torch = torch
        self.k, self.n, self.m, self.threads = code_k, code_n, bits_per_symbol, threads
        self.payload_bits = code_k - CRC_BITS[crc]
        self.crc_enc = CRCEncoder(crc, k=self.payload_bits)
        self.crc_dec = CRCDecoder(self.crc_enc)
        self.encoder = LDPC5GEncoder(code_k, code_n, num_bits_per_symbol=bits_per_symbol)
        self.decoder = LDPC5GDecoder(self.encoder, num_iter=num_iter, hard_out=True)
        self.mapper = Mapper("qam", bits_per_symbol)
        self.demapper = Demapper("app", "qam", bits_per_symbol)

    def encode(self, payload: np.ndarray) -> np.ndarray:
        """``[b, k - crc]`` {0, 1} payload bits -> ``[b, n / m]`` complex64 symbols."""
        with torch_threads(self.threads), self.torch.no_grad():
            u = self.torch.as_tensor(payload, dtype=self.torch.float32)
            x = self.mapper(self.encoder(self.crc_enc(u)))
        return x.numpy().astype(np.complex64, copy=False)

    def decode(self, symbols: np.ndarray, noise_var: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Equalised ``[b, n / m]`` symbols and noise variances -> payload bits and CRC flags.

        Output
        ------
        payload : numpy.ndarray
            ``[b, k - crc]`` uint8 decoded payload bits (wrong where the block failed).
        ok : numpy.ndarray
            ``[b]`` bool, the block's CRC holds.
        """
        torch = self.torch
        with torch_threads(self.threads), torch.no_grad():
            y = torch.as_tensor(np.ascontiguousarray(symbols, dtype=np.complex64))
            no = torch.as_tensor(np.ascontiguousarray(noise_var, dtype=np.float32))
            u_hat = self.decoder(self.demapper(y, no))
            payload, ok = self.crc_dec(u_hat)
        return payload.numpy().astype(np.uint8), ok.numpy().reshape(-1).astype(bool)
