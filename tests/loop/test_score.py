"""The driving score follows the CARLA leaderboard 1.0 rules, one rule per test."""

from __future__ import annotations

import numpy as np
import pytest

from tocd_bench.contract import Event, Route, StepInfo
from tocd_bench.loop.score import INFRACTION_KINDS, PENALISED_KINDS, ScoreConfig, ScoreTracker

TAU = 0.05


def straight_route(length: int = 200) -> Route:
    """A route due east from (0, 0), one point per metre."""
    x = np.arange(length + 1, dtype=np.float64)
    return Route(np.stack([x, np.zeros_like(x)], axis=1), np.full(len(x), 4, np.int8))


def drive(
    tracker: ScoreTracker,
    xs,
    y: float = 0.0,
    speed: float = 5.0,
    inside=lambda x: True,
    events=lambda slot, x: [],
    start: int = 0,
) -> tuple[str | None, int]:
    """Feed positions ``(x, y)``, one per slot; returns (termination, last slot)."""
    slot = start
    for slot, x in enumerate(xs, start):
        reason = tracker.update(slot, StepInfo((x, y), speed, inside(x), events(slot, x)))
        if reason is not None:
            return reason, slot
    return None, slot


def events_at(kind: str, hits: dict[int, int]):
    """An ``events`` callback: one ``kind`` event at each slot of ``hits`` ({slot: other_id})."""
    return lambda slot, x: [Event(kind, slot, (x, 0.0), hits[slot])] if slot in hits else []


def full_drive(tracker: ScoreTracker, **kw) -> str | None:
    return drive(tracker, np.arange(0.0, 205.0, 0.25), **kw)[0]


def test_clean_drive_completes_with_full_score():
    tracker = ScoreTracker(ScoreConfig(), straight_route(), TAU)
    assert full_drive(tracker) == "completed"
    score = tracker.finish()
    assert score.termination == "completed"
    assert score.driving_score == 100.0 and score.route_completion == 100.0
    assert score.infraction_penalty == 1.0
    assert score.infractions == dict.fromkeys(INFRACTION_KINDS, 0)
    assert score.infraction_list == []
    assert score.distance_driven_m == pytest.approx(tracker.route_length, abs=10.5)


def test_defaults_are_carlas():
    cfg = ScoreConfig()
    assert [cfg.penalty(k) for k in PENALISED_KINDS] == [0.50, 0.60, 0.65, 0.70, 0.80]
    assert cfg.deviation_max_m == 30.0 and cfg.blocked_speed == 0.1
    assert cfg.route_timeout_s(100.0) == int(0.8 * 100.0 + 5.0)


@pytest.mark.parametrize("kind", PENALISED_KINDS)
def test_each_penalty_multiplies(kind):
    cfg = ScoreConfig()
    tracker = ScoreTracker(cfg, straight_route(), TAU)

    assert full_drive(tracker, events=events_at(kind, {100: 7})) == "completed"
    score = tracker.finish()
    assert score.infraction_penalty == pytest.approx(cfg.penalty(kind))
    assert score.driving_score == pytest.approx(100.0 * cfg.penalty(kind))
    assert score.infractions[kind] == 1
    (entry,) = score.infraction_list
    assert entry["kind"] == kind and entry["slot"] == 100 and entry["other_id"] == 7
    assert entry["time_s"] == pytest.approx(100 * TAU)
    assert entry["position"] == [25.0, 0.0]


def test_penalties_of_different_infractions_multiply():
    tracker = ScoreTracker(ScoreConfig(), straight_route(), TAU)
    hits = {
        40: Event("collision_pedestrian", 40, (10.0, 0.0), 1),
        400: Event("red_light", 400, (100.0, 0.0), 2),
    }
    full_drive(tracker, events=lambda slot, x: [hits[slot]] if slot in hits else [])
    assert tracker.finish().infraction_penalty == pytest.approx(0.50 * 0.70)


def test_same_actor_twice_in_a_short_time_counts_once():
    tracker = ScoreTracker(ScoreConfig(), straight_route(), TAU)
    # Same vehicle 24 slots (1.2 s) and 6 m apart: CARLA's last-id memory (5 s) drops it.
    hits = {100: 3, 124: 3}
    full_drive(tracker, events=events_at("collision_vehicle", hits))
    score = tracker.finish()
    assert score.infractions["collision_vehicle"] == 1
    assert score.infraction_penalty == pytest.approx(0.60)


def test_same_actor_counts_again_after_the_id_memory():
    tracker = ScoreTracker(ScoreConfig(), straight_route(), TAU)
    hits = {100: 3, 300: 3}  # 10 s and 50 m apart
    full_drive(tracker, events=events_at("collision_vehicle", hits))
    assert tracker.finish().infractions["collision_vehicle"] == 2


def test_collision_near_a_counted_one_is_ignored():
    tracker = ScoreTracker(ScoreConfig(), straight_route(), TAU)
    # Other actors: 1 m on from the first collision (ignored), then 20 m on (counted).
    full_drive(tracker, events=events_at("collision_static", {100: 1, 104: 2, 180: 4}))
    assert tracker.finish().infractions["collision_static"] == 2


def test_a_red_light_counts_once_while_it_is_the_last_one_run():
    tracker = ScoreTracker(ScoreConfig(), straight_route(), TAU)
    full_drive(tracker, events=events_at("red_light", {100: 9, 101: 9, 500: 10}))
    score = tracker.finish()
    assert score.infractions["red_light"] == 2
    assert score.infraction_penalty == pytest.approx(0.70**2)


def test_outside_lane_fraction_scales_the_penalty():
    tracker = ScoreTracker(ScoreConfig(), straight_route(), TAU)
    assert full_drive(tracker, inside=lambda x: not 50.0 <= x < 100.0) == "completed"
    score = tracker.finish()
    assert score.outside_lane_m == pytest.approx(50.0, abs=1.5)
    assert score.outside_lane_fraction == pytest.approx(
        score.outside_lane_m / score.route_progress_m
    )
    assert score.outside_lane_fraction == pytest.approx(0.25, abs=0.01)
    assert score.infraction_penalty == pytest.approx(1.0 - score.outside_lane_fraction)
    assert score.driving_score == pytest.approx(100.0 * (1.0 - score.outside_lane_fraction))
    assert score.infractions["outside_route_lanes"] == 1
    (entry,) = score.infraction_list
    assert entry["kind"] == "outside_route_lanes" and 49.0 <= entry["position"][0] <= 51.0


def test_outside_lane_penalty_can_be_switched_off():
    tracker = ScoreTracker(ScoreConfig(outside_lanes_penalty=False), straight_route(), TAU)
    full_drive(tracker, inside=lambda x: x < 100.0)
    score = tracker.finish()
    assert score.outside_lane_fraction > 0.4 and score.infraction_penalty == 1.0


def test_leaving_the_route_by_30_m_terminates():
    tracker = ScoreTracker(ScoreConfig(), straight_route(), TAU)
    reason, slot = drive(tracker, np.arange(0.0, 50.0, 0.25))
    assert reason is None
    reason, slot = drive(tracker, [50.0], y=30.5, start=slot + 1)
    assert reason == "route_deviation"
    score = tracker.finish()
    assert score.termination == "route_deviation"
    assert score.infractions["route_deviation"] == 1
    assert score.infraction_list[-1]["position"] == [50.0, 30.5]
    assert score.route_completion == pytest.approx(24.5, abs=0.6)
    # Later slots change nothing.
    assert tracker.update(slot + 1, StepInfo((60.0, 0.0), 5.0, True)) == "route_deviation"


def test_driving_beside_the_route_for_30_percent_terminates():
    # 20 m off the route: beyond the 15 m "safe" distance, within the 30 m limit.
    tracker = ScoreTracker(ScoreConfig(), straight_route(), TAU)
    reason, slot = drive(tracker, np.arange(0.0, 205.0, 0.25), y=20.0)
    assert reason == "route_deviation"
    assert 0.30 * 200 < slot * 0.25 < 0.30 * 200 + 3


def test_standing_still_terminates_as_blocked():
    cfg = ScoreConfig(blocked_time_s=2.0)
    tracker = ScoreTracker(cfg, straight_route(), TAU)
    reason, slot = drive(tracker, [5.0] * 200, speed=0.0)
    assert reason == "blocked"
    assert slot * TAU == pytest.approx(2.05)  # strictly more than 2 s below 0.1 m/s
    assert tracker.finish().infractions["blocked"] == 1


def test_a_wait_shorter_than_the_blocked_time_is_fine():
    tracker = ScoreTracker(ScoreConfig(blocked_time_s=2.0), straight_route(), TAU)
    reason, slot = drive(tracker, [5.0] * 30, speed=0.0)
    assert reason is None
    reason, slot = drive(tracker, [5.0], speed=1.0, start=slot + 1)
    assert reason is None
    reason, _ = drive(tracker, [5.0] * 30, speed=0.0, start=slot + 1)
    assert reason is None


def test_route_timeout():
    tracker = ScoreTracker(ScoreConfig(), straight_route(100), TAU)
    assert tracker.timeout_s == 85.0  # int(0.8 * 100 m + 5 s)
    creep = np.arange(0, 2000) * 0.5 * TAU  # 0.5 m/s: too slow, but not blocked
    reason, slot = drive(tracker, creep, speed=0.5)
    assert reason == "timeout"
    assert slot == 1701  # first slot with t > 85 s
    score = tracker.finish()
    assert score.termination == "timeout" and score.infractions["timeout"] == 1
    assert 0.0 < score.route_completion < 100.0


def test_partial_route_completion():
    tracker = ScoreTracker(ScoreConfig(), straight_route(200), TAU)
    drive(tracker, np.arange(0.0, 50.25, 0.25))
    score = tracker.finish(reason="max_slots")
    assert score.termination == "max_slots"
    assert score.route_completion == pytest.approx(24.5, abs=0.6)  # 49 m of 200 m passed
    assert score.driving_score == pytest.approx(score.route_completion)


def test_world_reported_completion_counts_as_100():
    tracker = ScoreTracker(ScoreConfig(), straight_route(200), TAU)
    drive(tracker, np.arange(0.0, 150.0, 0.25))
    score = tracker.finish(completed=True)
    assert score.termination == "completed" and score.route_completion == 100.0


def test_repeated_route_points_do_not_stall_completion():
    route = straight_route()
    doubled = Route(np.repeat(route.points, 2, axis=0), np.repeat(route.commands, 2))
    tracker = ScoreTracker(ScoreConfig(), doubled, TAU)
    assert full_drive(tracker) == "completed"


def test_unknown_event_kind_is_refused():
    tracker = ScoreTracker(ScoreConfig(), straight_route(), TAU)
    with pytest.raises(ValueError, match="unknown event kind 'collision_pedestrain'"):
        tracker.update(
            0, StepInfo((0.0, 0.0), 0.0, True, [Event("collision_pedestrain", 0, (0, 0))])
        )
