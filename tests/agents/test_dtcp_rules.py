"""DTCP's command rule: the paper's three cases, DTCP-5's, and l_p from the delay."""

from __future__ import annotations

import math

import pytest
from tocd_bench_plugins.agents._tcp.controller import BranchCommand
from tocd_bench_plugins.agents.dtcp.rules import PredictionRule, combine

# step k of each branch steers k / 10 (traj) and -k / 10 (ctrl): the step taken shows
TRAJ = [BranchCommand(k / 10, 0.5, 0.0) for k in range(21)]
CTRL = [BranchCommand(-k / 10 if k else 0.2, 0.1, 0.0) for k in range(21)]


def fused(turning: bool, delta: int, rule: PredictionRule):
    return combine(TRAJ.__getitem__, CTRL.__getitem__, turning=turning, delta=delta, rule=rule,
                   lambda_c=0.7, max_horizon=20)


def test_turning_at_or_above_the_threshold_takes_the_predicted_step_trusting_the_trajectory(
) -> None:
    a = fused(True, 12, PredictionRule(10))
    assert a.steer == pytest.approx(0.7 * 1.2 + 0.3 * -1.2)  # step 12
    assert a.throttle == pytest.approx(0.7 * 0.5 + 0.3 * 0.1)


def test_turning_below_the_threshold_takes_step_zero_trusting_the_trajectory() -> None:
    a = fused(True, 8, PredictionRule(10))
    assert a.steer == pytest.approx(0.7 * 0.0 + 0.3 * 0.2)


def test_going_straight_takes_step_zero_trusting_the_control_branch() -> None:
    a = fused(False, 16, PredictionRule(10))
    assert a.steer == pytest.approx(0.7 * 0.2 + 0.3 * 0.0)
    assert a.throttle == pytest.approx(0.7 * 0.1 + 0.3 * 0.5)


def test_dtcp5_predicts_going_straight_too() -> None:
    rule = PredictionRule(delta_t=0.0, predict_straight=True)
    a = fused(False, 4, rule)
    assert a.steer == pytest.approx(0.7 * -0.4 + 0.3 * 0.4)


def test_the_horizon_is_the_delay_capped_by_what_the_network_predicts() -> None:
    rule = PredictionRule(delta_t=0)
    assert [rule.horizon(d, True, 20) for d in (0, 3, 20, 25)] == [0, 3, 20, 20]
    assert PredictionRule(delta_t=math.inf).horizon(20, True, 20) == 0
    dtcp1 = PredictionRule(delta_t=10.0)
    assert dtcp1.horizon(9, True, 20) == 0
    assert dtcp1.horizon(10, True, 20) == 10
    assert dtcp1.horizon(10, False, 20) == 0
    with pytest.raises(ValueError, match="cannot be negative"):
        rule.horizon(-1, True, 20)


@pytest.mark.parametrize(("preset", "selected", "delta_t", "straight"), [
    ("dtcp1", 1024, 10.0, False), ("dtcp2", 504, 10.0, False), ("dtcp3", 1024, 0.0, False),
    ("dtcp4", 1024, math.inf, False), ("dtcp5", 1024, 0.0, True)])
def test_a_preset_sets_the_papers_symbols_and_rule(preset, selected, delta_t, straight) -> None:
    from tocd_bench.jobs import hydra_app

    cfg = hydra_app.compose([f"+preset={preset}"])
    assert (cfg.codec.name, cfg.agent.name) == ("jscc_vib", "dtcp")
    assert (cfg.codec.selected, cfg.agent.delta_t, cfg.agent.predict_straight) == (
        selected, delta_t, straight)


def test_tocd_bench_plugins_lists_the_presets() -> None:
    from tocd_bench.cli.plugins import presets

    listed = {p["name"]: p["summary"] for p in presets()}
    assert list(listed) == ["dtcp1", "dtcp2", "dtcp3", "dtcp4", "dtcp5"]
    assert "504 strongest" in listed["dtcp2"] and "never a predicted" in listed["dtcp4"]
