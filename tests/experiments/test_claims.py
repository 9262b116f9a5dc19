"""The paper's claims judged from curves: holds, does not hold (by how much), not available."""

from __future__ import annotations

from tocd_bench.experiments.claims import judge, load, ratio_at


def pts(*xy: tuple[float, float]) -> list[tuple[float, float, None, int]]:
    return [(x, y, None, 96) for x, y in xy]


SNR = {"snr": {"JPEG": pts((0, 1.0), (5, 10.0), (10, 60.0)),
               "JPEG2000": pts((0, 0.5), (5, 20.5), (10, 70.0)),
               "BPG": pts((0, 1.9), (5, 3.0), (10, 80.0)),
               "DTCP-1": []}}


def claim(claim_id: str) -> dict:
    return next(c for c in load()["claims"] if c["id"] == claim_id)


def test_every_claim_names_a_known_experiment_and_operator() -> None:
    data = load()
    assert {c["experiment"] for c in data["claims"]} == {"bandwidth", "snr", "selection",
                                                         "delay"}
    for c in data["claims"]:
        for check in c["checks"]:
            assert check["op"] in ("<", "<=", ">", ">=")
    assert data["values"]["snr"]["DTCP-1"] == {5: 59.78, 0: 49.29}


def test_a_claim_on_measured_curves_holds_or_says_by_how_much_it_does_not() -> None:
    only_classical = {**claim("snr-low"), "checks": claim("snr-low")["checks"][:2]}
    (held,) = judge([only_classical], SNR)
    assert held.verdict == "holds", held.detail
    ten = {**claim("snr-10db"), "checks": claim("snr-10db")["checks"][:1]}
    (missed,) = judge([ten], SNR)
    assert missed.verdict == "does not hold"
    assert "BPG 80.0 at 10, by 8.0 on the wrong side of < 72" in missed.detail


def test_a_claim_on_a_curve_not_measured_is_not_available() -> None:
    (verdict,) = judge([claim("snr-10db")], SNR)
    assert (verdict.verdict, verdict.detail) == ("not available", "DTCP-1 not measured")
    (verdict,) = judge([claim("delay-dtcp5")], {})
    assert verdict.verdict == "not available"


def test_the_bandwidth_saving_is_taken_where_each_curve_reaches_ds_90() -> None:
    assert ratio_at(pts((0.05, 20.0), (0.1, 80.0), (0.2, 95.0)), 90.0) == \
        0.1 + (10 / 15) * 0.1
    assert ratio_at(pts((0.05, 20.0)), 90.0) is None
    curves = {"bandwidth": {"JPEG": pts((0.1, 50.0), (0.2, 95.0)),
                            "JPEG2000": pts((0.1, 91.0)),
                            "BPG": pts((0.05, 10.0)),
                            "DTCP-1": pts((0.0005, 92.0))}}
    (verdict,) = judge([claim("bandwidth-saving")], curves)
    assert verdict.verdict == "holds"
    assert "DTCP-1 reaches DS 90 at 0.0005, JPEG2000 at 0.1: 99.50 % saved" in verdict.detail
