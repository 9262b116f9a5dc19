"""The digital link: bit-true Sionna chain, PHY abstraction, config checks."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from tocd_bench.contract import Channel, ChannelOutput, PluginConfig
from tocd_bench.link import DigitalLink, LinkConfig, check_code, load_table
from tocd_bench.link.abstraction import effective_snr_db
from tocd_bench.link.qam import hard_bits, map_bits, qam_points


@dataclass
class FadingConfig(PluginConfig):
    snr_db: float = 20.0  # [dB]
    rayleigh: bool = False  # one Rayleigh gain per 512 symbols (half a block), else AWGN


class LocalChannel(Channel):
    """AWGN or block-Rayleigh with ZF, so these tests do not depend on the channel plugins."""

    def __init__(self, cfg: FadingConfig) -> None:
        super().__init__(cfg)
        self.sent: list[int] = []

    def transmit(self, symbols: np.ndarray) -> ChannelOutput:
        n, no = symbols.shape[0], 10 ** (-self.cfg.snr_db / 10)
        self.sent.append(n)
        h = np.ones(n, dtype=np.complex64)
        if self.cfg.rayleigh:
            g = self.rng.standard_normal(-(-n // 512)) + 1j * self.rng.standard_normal(-(-n // 512))
            h = np.repeat(g / np.sqrt(2), 512)[:n].astype(np.complex64)
        noise = (self.rng.standard_normal(n) + 1j * self.rng.standard_normal(n)) * np.sqrt(no / 2)
        return ChannelOutput(
            symbols=(symbols + noise / h).astype(np.complex64),
            csi=h,
            noise_var=(no / np.abs(h) ** 2).astype(np.float32),
        )


def channel(snr_db: float, seed: int = 0, rayleigh: bool = False) -> LocalChannel:
    ch = LocalChannel(FadingConfig(snr_db=snr_db, rayleigh=rayleigh))
    ch.seed(np.random.default_rng(seed))
    return ch


def random_bytes(n: int, seed: int = 1) -> bytes:
    return np.random.default_rng(seed).integers(0, 256, n, dtype=np.uint8).tobytes()


@pytest.fixture(scope="module")
def bit_true() -> DigitalLink:
    """One bit-true link per module: importing Sionna costs ~4.5 s."""
    return DigitalLink(LinkConfig(mode="bit_true"))


def test_bit_true_noiseless_round_trip(bit_true: DigitalLink) -> None:
    for size in (1, 253, 254, 700):  # 253 bytes = one block's 2024 payload bits
        data = random_bytes(size, seed=size)
        ch = channel(200.0)
        received, report, csi = bit_true.send(data, ch)
        assert received == data
        assert report.block_errors == 0
        assert report.blocks == -(-8 * size // 2024)
        # what symbols_for promised is what went over the air
        assert ch.sent == [bit_true.symbols_for(size)] == [report.channel_uses]
        assert report.channel_uses == report.blocks * 1024
        assert csi is not None and csi.symbols.shape == (report.channel_uses,)


def test_symbols_for_counts_crc_and_padding() -> None:
    link = DigitalLink(LinkConfig(mode="error_free"))
    assert [link.symbols_for(n) for n in (0, 1, 253, 254, 506, 507)] == [0, 1024, 1024] + [
        2048,
        2048,
        3072,
    ]
    data = random_bytes(300)
    received, report, csi = link.send(data, channel(-10.0))
    assert (received, report.blocks, report.block_errors, csi) == (data, 2, 0, None)


def test_bit_true_low_snr_fails_and_crc_detects(bit_true: DigitalLink) -> None:
    data = random_bytes(600)
    received, report, _ = bit_true.send(data, channel(3.0))
    assert report.block_errors == report.blocks == 3
    assert received != data and len(received) == len(data)


def test_bit_true_same_seed_same_bytes(bit_true: DigitalLink) -> None:
    data = random_bytes(500)
    # 6.75 dB sits in the waterfall: outcomes depend on the noise draw
    first = bit_true.send(data, channel(6.75, seed=3))[0]
    assert bit_true.send(data, channel(6.75, seed=3))[0] == first


def test_numpy_qam_is_sionnas(bit_true: DigitalLink) -> None:
    from sionna.phy.mapping import Constellation

    for m in (2, 4, 6, 8):
        np.testing.assert_allclose(qam_points(m), Constellation("qam", m).points.numpy(), atol=1e-6)
        bits = np.random.default_rng(m).integers(0, 2, (3, 120 * m), dtype=np.uint8)
        np.testing.assert_array_equal(hard_bits(map_bits(bits, m) + 0.02, m), bits)


@pytest.mark.filterwarnings("ignore:Effective coderate")
def test_check_code_agrees_with_sionna(bit_true: DigitalLink) -> None:
    from sionna.phy.fec.ldpc import LDPC5GEncoder

    cases = [
        (2048, 6144),
        (100, 400),
        (100, 600),
        (3840, 16000),
        (3900, 16002),
        (4000, 12000),
        (4000, 10002),
        (8448, 9000),
        (8448, 25344),
        (500, 510),
        (2048, 6150),
        (3825, 5100),
    ]
    for k, n in cases:
        try:
            LDPC5GEncoder(k, n, num_bits_per_symbol=6)
            sionna_ok = True
        except ValueError:
            sionna_ok = False
        try:
            check_code(LinkConfig(code_k=k, code_n=n))
            ours_ok = True
        except ValueError:
            ours_ok = False
        assert ours_ok == sionna_ok, (k, n)


@pytest.mark.parametrize(
    ("overrides", "needle"),
    [
        ({"code_k": 9000, "code_n": 27000}, "8448"),
        ({"code_k": 2048, "code_n": 12000}, "[1/5, 0.95]"),
        ({"code_k": 3900, "code_n": 16002}, "base graph 2"),
        ({"code_n": 6145}, "multiple of m=6"),
        ({"bits_per_symbol": 5}, "bits_per_symbol"),
        ({"crc": "CRC99"}, "link.crc"),
        ({"mode": "psychic"}, "link.mode"),
        ({"table": "/nonexistent.json"}, "calibrate-link"),
    ],
)
def test_bad_config_one_line_error(overrides: dict, needle: str) -> None:
    with pytest.raises(ValueError) as info:
        DigitalLink(LinkConfig(**overrides))
    message = str(info.value)
    assert needle in message and "\n" not in message


def test_abstraction_table_lookup() -> None:
    table = load_table(LinkConfig())
    grid = np.asarray(table.snr_db)
    np.testing.assert_allclose(table.lookup(grid), np.minimum.accumulate(table.bler))
    fine = table.lookup(np.linspace(grid[0] - 3, grid[-1] + 3, 500))
    assert np.all(np.diff(fine) <= 0) and fine[0] == 1.0 and fine[-1] == table.bler[-1]
    # the reference waterfall of this code (STACK-NOTES): ~1 at 6 dB, 0 at 8.5 dB
    assert table.lookup(np.array([6.0]))[0] > 0.9 and table.lookup(np.array([8.5]))[0] < 0.01
    assert sum(table.blocks) >= 1000 and table.recipe["command"].startswith("tocd-bench")


def test_miesm_of_flat_channel_is_its_snr() -> None:
    snr = np.array([-5.0, 3.0, 7.0, 15.0])
    noise_var = np.repeat(10 ** (-snr / 10)[:, None], 100, axis=1)
    np.testing.assert_allclose(effective_snr_db(noise_var, 6), snr, atol=0.02)
    # a block half lost to a deep fade is worse than its mean SNR says
    mixed = np.concatenate([np.full(50, 10**-2.0), np.full(50, 10.0)])[None, :]
    assert effective_snr_db(mixed, 6)[0] < 10 * np.log10(np.mean(1 / mixed))


def test_abstraction_high_snr_error_free() -> None:
    link = DigitalLink(LinkConfig())
    assert link.cfg.mode == "abstraction"
    data = random_bytes(5000)
    received, report, csi = link.send(data, channel(30.0))
    assert received == data and report.block_errors == 0 and report.blocks == 20
    assert csi is not None and csi.noise_var.shape == (20 * 1024,)


def test_abstraction_failed_blocks_corrupt_bytes() -> None:
    link = DigitalLink(LinkConfig())
    data = random_bytes(2000)
    received, report, _ = link.send(data, channel(4.0))
    assert report.block_errors == report.blocks == 8
    sent = np.unpackbits(np.frombuffer(data, np.uint8))
    flips = np.mean(sent != np.unpackbits(np.frombuffer(received, np.uint8)))
    # the raw bit error rate of the sign bits of 64-QAM at 4 dB, a few percent
    assert 0.005 < flips < 0.2


def test_abstraction_same_seed_same_bytes() -> None:
    data = random_bytes(3000)
    outs = []
    for _ in range(2):
        link = DigitalLink(LinkConfig())
        link.seed(np.random.default_rng(7))
        outs.append(link.send(data, channel(12.0, seed=5, rayleigh=True)))
    assert outs[0][0] == outs[1][0] and outs[0][1] == outs[1][1]
    assert outs[0][1].block_errors > 0  # the fading frame had a bad patch


def test_abstraction_fading_failures_follow_snr() -> None:
    link = DigitalLink(LinkConfig())
    link.seed(np.random.default_rng(0))
    rates = []
    for snr in (5.0, 15.0, 30.0):
        ch = channel(snr, rayleigh=True)
        reports = [link.send(random_bytes(253 * 4), ch)[1] for _ in range(10)]
        rates.append(sum(r.block_errors for r in reports) / sum(r.blocks for r in reports))
    assert rates[0] > rates[1] > rates[2]


def test_calibrate_command_writes_table(bit_true: DigitalLink, tmp_path) -> None:
    import typer
    from typer.testing import CliRunner

    from tocd_bench.cli import calibrate

    app = typer.Typer()
    app.callback()(lambda: None)
    calibrate.register(app)
    out = tmp_path / "table.json"
    args = ["calibrate-link", "--snr", "3,30", "--blocks", "4", "--min-errors", "2"]
    result = CliRunner().invoke(app, [*args, "--out", str(out)])
    assert result.exit_code == 0, result.output
    table = load_table(LinkConfig(table=str(out)))
    assert (table.snr_db, table.bler, table.blocks) == ([3.0, 30.0], [1.0, 0.0], [4, 4])
    assert table.recipe["seed"] == 0 and table.recipe["sionna"]
    with pytest.raises(ValueError, match="START:STOP:STEP"):
        calibrate.parse_grid("6:oops")
