"""JSCC-VIB's symbol selection: top-l by energy, zero-filled, and its index side information."""

from __future__ import annotations

import math

import pytest
import torch
from tocd_bench_plugins.codecs._jscc_net import index_bits, keep_strongest, power_normalise


def test_the_l_strongest_symbols_are_kept_and_the_rest_zeroed() -> None:
    # complex symbols (1, 0), (0, 3), (2, 2), (0.5, 0.5): energies 1, 9, 8, 0.5
    x = torch.tensor([[1.0, 0.0, 0.0, 3.0, 2.0, 2.0, 0.5, 0.5]])
    kept = keep_strongest(x, 2)
    assert kept.tolist() == [[0.0, 0.0, 0.0, 3.0, 2.0, 2.0, 0.0, 0.0]]
    assert torch.equal(keep_strongest(x, 4), x)


def test_each_row_selects_its_own_symbols() -> None:
    torch.manual_seed(0)
    x = power_normalise(torch.randn(5, 2 * 64))
    kept = keep_strongest(x, 16)
    energy = x.view(5, 64, 2).pow(2).sum(2)
    sent = kept.view(5, 64, 2).pow(2).sum(2) > 0
    assert sent.sum(1).tolist() == [16] * 5
    for row in range(5):  # every sent symbol is at least as strong as every dropped one
        assert energy[row][sent[row]].min() >= energy[row][~sent[row]].max()


def test_a_selection_outside_one_to_l_z_is_refused() -> None:
    x = torch.zeros(1, 8)
    for bad in (0, 5):
        with pytest.raises(ValueError, match=r"selected symbols must be in 1\.\.4 \(l_z\)"):
            keep_strongest(x, bad)


def test_index_bits_are_the_fewest_a_code_needs() -> None:
    assert index_bits(1024, 1024) == 0
    assert index_bits(1024, 1023) == 10  # which one of 1024 was dropped
    assert index_bits(1024, 504) == math.ceil(math.log2(math.comb(1024, 504)))
    assert 1000 < index_bits(1024, 504) < 1024  # just under a bitmap
