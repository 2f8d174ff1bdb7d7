"""Evaluation metrics on hand-made episode logs whose answers are known (DESIGN.md section 6)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from magwarp.evaluation.metrics import (
    EpisodeLog,
    by_placement_failures,
    episode_mean_velocity,
    episode_retention,
    episode_rmse,
    mean_std,
    placement_failures,
    recovery_counts,
    recovery_rate,
    retention,
    summarize,
    touchdown_tilt,
    tracking,
    velocity_rmse,
)
from magwarp.evaluation.report import (
    DIAGNOSTIC_KEYS,
    LATE_DIAGNOSTIC_KEYS,
    SchemaError,
    check_schema,
    diagnostic_lines,
    dumps,
    markdown,
)

H = 10.0


def _log(length: float, termination: str | None, failures=(), **kw) -> EpisodeLog:
    return EpisodeLog(
        length_s=length, horizon_s=H, termination=termination, failure_times=tuple(failures), **kw
    )


def _strict_loads(text: str):
    def bad(name):
        raise ValueError(f"non-strict JSON constant {name}")

    return json.loads(text, parse_constant=bad)


# --------------------------------------------------------------------------- recovery


def test_fall_1p5_s_after_a_failure_recovers_for_1p2_only():
    log = _log(3.5, "fell", [2.0])
    assert recovery_rate(log, 1.2) == 1.0
    assert recovery_rate(log, 2.4) == 0.0
    assert recovery_rate(log, 3.6) == 0.0


def test_failure_2_s_before_the_horizon_counts_only_for_1p2():
    survived = _log(H, None, [8.0])
    assert recovery_counts(survived, 1.2) == (1, 1)
    assert recovery_counts(survived, 2.4) == (0, 0)
    assert recovery_counts(survived, 3.6) == (0, 0)
    assert recovery_rate(survived, 2.4) is None and recovery_rate(survived, 3.6) is None
    fell = _log(9.0, "fell", [8.0])  # fell 1 s after it: not recovered at 1.2
    assert recovery_rate(fell, 1.2) == 0.0
    assert recovery_rate(fell, 2.4) is None


def test_recovery_boundaries():
    # a termination exactly dT after the failure is "within dT": not recovered
    assert recovery_rate(_log(3.2, "stuck", [2.0]), 1.2) == 0.0
    assert recovery_rate(_log(3.22, "stuck", [2.0]), 1.2) == 1.0
    # a failure exactly at T_hor - dT is counted, one control step later is not
    assert recovery_counts(_log(H, None, [H - 2.4]), 2.4) == (1, 1)
    assert recovery_counts(_log(H, None, [H - 2.4 + 0.02]), 2.4) == (0, 0)


def test_episode_rates_mix_recovered_and_lost_failures():
    # failures at 1.0 and 4.0, fell at 5.0: at 1.2 both counted, only the first recovers
    log = _log(5.0, "fell", [1.0, 4.0])
    assert recovery_rate(log, 1.2) == 0.5
    assert recovery_rate(log, 2.4) == 0.5
    assert recovery_rate(log, 3.6) == 0.5  # 1.0 survives 4 s > 3.6; 4.0 only 1 s


def test_episodes_without_failures_are_left_out_of_the_recovery_mean():
    logs = [
        _log(H, None, [1.0]),  # 1.0 at every dT
        _log(H, None, []),  # no failure: no recovery value
        _log(5.0, "fell", [1.0, 4.0]),  # 0.5
        _log(H, None, [9.5]),  # 9.5 > T_hor - 1.2: counted nowhere
    ]
    res = summarize(logs, p_attach=0.85, theta_deg=90.0, horizon_s=H)
    rec = res["recovery_rate"]
    assert rec["1.2"] == {"mean": 0.75, "std": 0.25, "n": 2}
    assert rec["3.6"]["n"] == 2
    assert res["adhesion_failures"] == 4
    assert [recovery_rate(lg, 1.2) for lg in logs[1:2]] == [None]


# --------------------------------------------------------------------------- other metrics


def test_retention_on_a_hand_made_pattern():
    swing = np.array([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]])
    attached = np.ones((4, 4), int)
    attached[1:, 0] = 0  # leg 0 detached in its three stance rows
    attached[0, 1] = 0  # ... and leg 1 in stance row 0
    attached[1, 1] = 0  # leg 1 detached while swinging: does not count
    force = np.full((4, 4), 600.0)
    force[2, 3] = 0.0  # attached but no force (e.g. over a patch): not retained
    # stance pairs: 12; lost: 3 (leg 0) + 1 (leg 1, row 0) + 1 (row 2 leg 3) = 5
    assert retention(swing, attached, force) == pytest.approx(7 / 12)
    log = EpisodeLog.from_steps(
        dt=0.02, horizon_s=H, velocity=np.zeros((4, 3)), command=(0, 0, 0), swing=swing,
        attached=attached, force_n=force,
    )  # fmt: skip
    assert (log.stance_samples, log.retained_samples) == (12, 7)
    assert episode_retention(log) == pytest.approx(7 / 12)
    assert log.length_s == pytest.approx(0.08)
    assert retention(np.ones((3, 4)), np.ones((3, 4)), np.ones((3, 4))) is None


def test_velocity_rmse_known_values():
    assert velocity_rmse([[0.1, 0, 0], [0.3, 0, 0]], (0.2, 0, 0)) == pytest.approx(0.1)
    assert velocity_rmse([[0, 0, 0.5]], (0, 0, 0)) == pytest.approx(0.5)
    v = np.array([[0.3, 0.4, 0.0], [0.2, -0.1, 0.3]])
    # errors (0.1, 0.5, -0.3) and 0: sqrt(0.35 / 2)
    assert velocity_rmse(v, (0.2, -0.1, 0.3)) == pytest.approx(math.sqrt(0.35 / 2))
    assert velocity_rmse(np.zeros((0, 3)), (0, 0, 0)) is None
    log = EpisodeLog.from_steps(
        dt=0.02, horizon_s=H, velocity=v, command=(0.2, -0.1, 0.3), swing=np.zeros((2, 4)),
        attached=np.ones((2, 4)), force_n=np.ones((2, 4)),
    )  # fmt: skip
    assert episode_rmse(log) == pytest.approx(velocity_rmse(v, (0.2, -0.1, 0.3)))
    assert episode_rmse(_log(H, None)) is None  # no samples: undefined, not NaN


def test_summary_of_terminations_and_walking_time():
    logs = [
        _log(H, None, vel_sq_sum=0.04, vel_samples=4, stance_samples=10, retained_samples=8),
        _log(4.0, "fell", vel_sq_sum=1.0, vel_samples=1, stance_samples=10, retained_samples=6),
        _log(6.0, "stuck", vel_sq_sum=0.0, vel_samples=0, stance_samples=0),
        _log(H, None, vel_sq_sum=0.16, vel_samples=1, stance_samples=4, retained_samples=4),
    ]
    r = summarize(logs, p_attach=1.0, theta_deg=90.0, horizon_s=H)
    assert r["episodes"] == 4
    assert r["terminations"] == {"fell": 1, "stuck": 1}
    assert r["early_termination_rate"] == 0.5
    assert r["avg_walking_time"]["mean"] == pytest.approx(7.5)
    assert r["avg_walking_time"]["std"] == pytest.approx(np.std([10, 4, 6, 10]))
    # RMSEs 0.1, 1.0, (undefined), 0.4
    assert r["vel_rmse"]["mean"] == pytest.approx(0.5)
    assert r["vel_rmse"]["std"] == pytest.approx(np.std([0.1, 1.0, 0.4]))
    # retentions 0.8, 0.6, (undefined), 1.0
    assert r["retention"]["mean"] == pytest.approx(0.8)
    assert all(v["n"] == 0 and v["mean"] is None for v in r["recovery_rate"].values())
    assert r["adhesion_failures"] == 0


def test_mean_std_never_nan():
    assert mean_std([]) == {"mean": None, "std": None}
    assert mean_std([None, float("nan"), 2.0]) == {"mean": 2.0, "std": 0.0}


def test_bad_termination_name_is_rejected():
    with pytest.raises(ValueError):
        _log(1.0, "timeout")


# --------------------------------------------------------------------------- diagnostics


def _moving_log(command, velocities, termination=None, failures=()) -> EpisodeLog:
    v = np.asarray(velocities, dtype=np.float64).reshape(-1, 3)
    return EpisodeLog.from_steps(
        dt=0.02, horizon_s=H, velocity=v, command=command, swing=np.zeros((len(v), 4)),
        attached=np.ones((len(v), 4)), force_n=np.ones((len(v), 4)), failure_times=failures,
        termination=termination,
    )  # fmt: skip


def test_tracking_gain_is_the_least_squares_slope_of_mean_velocity_on_command():
    rng = np.random.default_rng(7)
    commands = rng.uniform([-0.5, -0.3, -0.5], [0.5, 0.3, 0.5], size=(40, 3))
    true_gain = np.array([0.8, 0.3, -0.2])
    logs, means = [], []
    for c in commands:
        steps = int(rng.integers(5, 60))
        v = c * true_gain + rng.normal(0.0, 0.05, size=(steps, 3))
        logs.append(_moving_log(c, v))
        means.append(v.mean(axis=0))
    means = np.asarray(means)
    np.testing.assert_allclose(episode_mean_velocity(logs[0]), means[0])
    res = tracking(logs)
    for j, axis in enumerate(("vx", "vy", "wz")):
        ref = np.linalg.lstsq(commands[:, j : j + 1], means[:, j], rcond=None)[0][0]
        assert res["gain"][axis] == pytest.approx(ref, rel=1e-9)
        assert res["gain"][axis] == pytest.approx(true_gain[j], abs=0.1)
    assert res["speed"]["mean"] == pytest.approx(np.hypot(means[:, 0], means[:, 1]).mean())
    cspeed = np.hypot(commands[:, 0], commands[:, 1])
    assert res["command_speed"]["mean"] == pytest.approx(cspeed.mean())


def test_standing_still_has_gain_zero_and_standing_commands_have_none():
    still = [
        _moving_log((0.3, -0.2, 0.4), np.zeros((10, 3))),
        _moving_log((-0.1, 0.1, 0), np.zeros((5, 3))),
    ]
    res = tracking(still)
    assert res["gain"] == {"vx": 0.0, "vy": 0.0, "wz": 0.0}
    assert res["speed"]["mean"] == 0.0
    standing = tracking([_moving_log((0, 0, 0), np.full((4, 3), 0.1))])
    assert standing["gain"] == {"vx": None, "vy": None, "wz": None}
    # an episode without velocity samples is left out, not counted as standing still
    assert tracking([_log(0.02, "fell")])["speed"] == {"mean": None, "std": None}


def test_placement_failures_group_the_episodes_by_failed_start_draws():
    logs = [
        _log(H, None, []),
        _log(H, None, [0.0, 3.0]),  # one placement failure, one later failure
        _log(0.6, "fell", [0.0]),
        _log(0.4, "fell", [0.0, 0.0, 0.0]),
        _log(2.0, "stuck", [0.02]),  # a failure one step in is not a placement failure
    ]
    assert [placement_failures(lg) for lg in logs] == [0, 1, 1, 3, 0]
    groups = by_placement_failures(logs)
    assert groups == {
        "0": {"episodes": 2, "early_terminated": 1},
        "1": {"episodes": 2, "early_terminated": 1},
        "2": {"episodes": 0, "early_terminated": 0},
        "3": {"episodes": 1, "early_terminated": 1},
        "4": {"episodes": 0, "early_terminated": 0},
    }
    res = summarize(logs, p_attach=0.85, theta_deg=90.0, horizon_s=H)
    assert res["placement_failures"] == groups
    check_schema(_doc([res]))
    (line,) = diagnostic_lines(_doc([res]))
    assert "0: 1/2, 1: 1/2, 3: 1/1" in line


# --------------------------------------------------------------------------- touchdown tilt


def test_touchdown_tilt_pools_the_touchdowns_of_every_episode():
    rng = np.random.default_rng(3)
    tilts = [rng.uniform(0.0, 40.0, size=n) for n in (5, 0, 12)]
    logs = [
        EpisodeLog.from_steps(
            dt=0.02, horizon_s=H, velocity=np.zeros((4, 3)), command=(0.1, 0.0, 0.0),
            swing=np.zeros((4, 4)), attached=np.ones((4, 4)), force_n=np.ones((4, 4)),
            touchdown_tilts_deg=t,
        )
        for t in tilts
    ]  # fmt: skip
    pooled = np.concatenate(tilts)
    td = touchdown_tilt(logs)
    assert td["count"] == 17 and [lg.touchdowns for lg in logs] == [5, 0, 12]
    assert td["mean_deg"] == pytest.approx(pooled.mean())  # pooled, not a mean of means
    assert td["tilted_fraction"] == pytest.approx((pooled > 10.0).mean())
    assert td["tilted_above_deg"] == 10.0
    assert touchdown_tilt([logs[1]]) == {"count": 0, "mean_deg": None, "tilted_fraction": None,
                                         "tilted_above_deg": 10.0}  # fmt: skip
    res = summarize(logs, p_attach=1.0, theta_deg=90.0, horizon_s=H)
    assert res["touchdown_tilt"] == td
    check_schema(_doc([res]))
    (line,) = diagnostic_lines(_doc([res]))
    assert f"touchdowns 17, tilt {pooled.mean():.1f}° on average" in line


# --------------------------------------------------------------------------- JSON contract


def _doc(results):
    return {"label": "x", "controller": "hold", "seed": 0, "config": {}, "results": results}


def test_summary_is_strict_json_and_follows_the_schema():
    logs = [_log(3.5, "fell", [2.0], vel_sq_sum=1.0, vel_samples=2), _log(H, None)]
    doc = _doc([summarize(logs, p_attach=0.85, theta_deg=90.0, horizon_s=H)])
    text = dumps(doc)
    back = _strict_loads(text)
    check_schema(back)
    assert back["results"][0]["recovery_rate"]["2.4"] == {"mean": 0.0, "std": 0.0, "n": 1}
    # a NaN that slipped in is written as null, never as NaN
    doc["config"]["x"] = float("nan")
    assert _strict_loads(dumps(doc))["config"]["x"] is None


def test_schema_check_fails_on_broken_documents():
    good = summarize([_log(H, None)], p_attach=1.0, theta_deg=90.0, horizon_s=H)
    check_schema(_doc([good]))
    missing = {k: v for k, v in good.items() if k != "retention"}
    with pytest.raises(SchemaError):
        check_schema(_doc([missing]))
    with pytest.raises(SchemaError):
        check_schema(_doc([{**good, "early_termination_rate": 4.0}]))  # a percentage
    with pytest.raises(SchemaError):
        check_schema({**_doc([good]), "extra": 1})
    # a document written before the diagnostics validates; one with half of them does not
    legacy = {k: v for k, v in good.items() if k not in (*DIAGNOSTIC_KEYS, *LATE_DIAGNOSTIC_KEYS)}
    check_schema(_doc([legacy]))
    assert diagnostic_lines(_doc([legacy])) == []
    with pytest.raises(SchemaError):
        check_schema(_doc([{**legacy, "tracking": good["tracking"]}]))
    with pytest.raises(SchemaError):  # the touchdown tilt without the other diagnostics
        check_schema(_doc([{**legacy, "touchdown_tilt": good["touchdown_tilt"]}]))
    # a document of 2026-12-15 to 2026-12-20 has the diagnostics but no touchdown tilt
    check_schema(_doc([{k: v for k, v in good.items() if k not in LATE_DIAGNOSTIC_KEYS}]))
    with pytest.raises(SchemaError):  # a percentage where a fraction belongs
        check_schema(_doc([{**good, "touchdown_tilt": {**good["touchdown_tilt"],
                                                        "tilted_fraction": 40.0}}]))  # fmt: skip
    bad_groups = {**good["placement_failures"], "0": {"episodes": 0, "early_terminated": 0}}
    with pytest.raises(SchemaError):  # the groups no longer add up to the episodes
        check_schema(_doc([{**good, "placement_failures": bad_groups}]))


def test_markdown_has_the_table_i_layout():
    full = summarize([_log(3.5, "fell", [2.0])], p_attach=0.85, theta_deg=90.0, horizon_s=H)
    ideal = summarize([_log(H, None)], p_attach=1.0, theta_deg=90.0, horizon_s=H)
    md = markdown([{**_doc([ideal, full]), "label": "Full"}, {**_doc([ideal]), "label": "hold"}])
    lines = md.splitlines()
    i1 = lines.index(next(s for s in lines if s.startswith("**Results with p_attach = 1.0**")))
    i2 = lines.index(next(s for s in lines if s.startswith("**Results with p_attach = 0.85**")))
    assert i1 < i2
    assert "Recovery" not in lines[i1 + 2]  # p = 1.0: no recovery columns, as in the paper
    assert lines[i1 + 2].startswith("| Condition | Vel. RMSE (m/s) | Early Term. (%)")
    assert lines[i1 + 4].startswith("| Full |") and lines[i1 + 5].startswith("| hold |")
    assert "Recovery ΔT=1.2s (%)" in lines[i2 + 2]
    row = lines[i2 + 4].split("|")
    assert row[3].strip() == "100.00" and row[6].strip() == "100.00 ± 0.00"
    assert row[7].strip() == "0.00 ± 0.00" and row[2].strip() == "—"
