"""Sign and math checks of the RMP baseline against independent truths."""

from __future__ import annotations

import math

import numpy as np
import pytest

from agents.fields import FREE, OCCUPIED, LocalGridBuilder, geodesic_distance, signed_distance
from agents.rmp import PRESETS, PolicyTerm, RMPAgent, point_jacobian, resolve, se2_log
from sos_safety import InputError, Pose2D, se2_exp

N_BEAMS = 360
RECT = np.array([[0.315, 0.15], [-0.315, 0.15], [-0.315, -0.15], [0.315, -0.15]])
LOW, HIGH = np.array([-0.5, -0.5, -1.0]), np.array([0.5, 0.5, 1.0])


def make_agent(preset: str = "aggressive") -> RMPAgent:
    return RMPAgent(RECT, N_BEAMS, 5.0, LOW, HIGH, PRESETS[preset])


def wall_ranges(distance: float, half_width: float = 1.0) -> np.ndarray:
    """Ranges of a wall x = distance, |y| <= half_width, in front of the robot."""
    ang = -math.pi + 2 * math.pi * np.arange(N_BEAMS) / N_BEAMS
    r = np.full(N_BEAMS, 5.0)
    front = np.cos(ang) > 1e-6
    d = distance / np.where(front, np.cos(ang), 1.0)
    y = d * np.sin(ang)
    on = front & (np.abs(y) <= half_width) & (d < 5.0)
    r[on] = d[on]
    return r


def obstacle_accel(agent: RMPAgent, ranges: np.ndarray, twist: np.ndarray) -> np.ndarray:
    fields = agent.grid.build(ranges, np.array([1.0, 0.0]))
    terms = [t for t in agent.policies(fields, Pose2D(1.0, 0.0, 0.0), twist) if t.name.startswith("sdf_")]
    return resolve(terms, agent.weights)


def test_obstacle_ahead_decelerates():
    agent = make_agent()
    a = obstacle_accel(agent, wall_ranges(0.8), np.array([0.4, 0.0, 0.0]))
    assert a[0] < -1e-3
    # each obstacle policy alone also pushes back
    fields = agent.grid.build(wall_ranges(0.8), np.array([1.0, 0.0]))
    for name in ("sdf_obstacle", "sdf_obstacle_damping"):
        terms = [t for t in agent.policies(fields, Pose2D(1, 0, 0), np.array([0.4, 0, 0])) if t.name == name]
        assert resolve(terms, {})[0] < 0, name


@pytest.mark.parametrize("goal, sign", [((1.0, 0.0), (1, 0)), ((0.0, 1.0), (0, 1)), ((0.7, 0.7), (1, 1))])
def test_goal_pulls_towards_it(goal, sign):
    agent = make_agent()
    ranges = np.full(N_BEAMS, 5.0)
    for g in (np.array(goal), 0.2 * np.array(goal)):  # far (geodesic) and near (goal_position) regimes
        obs = np.concatenate([ranges, np.zeros(11)])
        action, diag = agent.predict(obs, {"reference": Pose2D(g[0], g[1], 0.0)})
        for k in range(2):
            if sign[k]:
                assert action[k] > 0.05
            else:
                assert abs(action[k]) < 0.2 * abs(action[1 - k])
        assert diag.status == "ok" and diag.certified is False and diag.map_time > 0 and diag.solve_time > 0


def test_geodesic_heading_turns_left_for_goal_left():
    agent = make_agent()
    obs = np.concatenate([np.full(N_BEAMS, 5.0), np.zeros(11)])
    action, _ = agent.predict(obs, {"reference": Pose2D(0.0, 1.5, 0.0)})
    assert action[2] > 0.05


def test_corner_jacobian_matches_finite_difference():
    rng = np.random.default_rng(0)
    for _ in range(5):
        p = rng.uniform(-0.5, 0.5, 2)
        xi = rng.uniform(-1, 1, 3)
        h = 1e-6
        moved = se2_exp(xi, h).transform(p[None, :])[0]
        np.testing.assert_allclose((moved - p) / h, point_jacobian(p) @ xi, atol=1e-5)
    agent = make_agent()
    corners = np.array([c.position for c in agent.control_points[1:]])
    assert {tuple(np.round(c, 6)) for c in corners} == {tuple(v) for v in RECT}


def test_sdf_single_cell_is_euclidean():
    occ = np.zeros((21, 31), dtype=bool)
    occ[7, 12] = True
    res = 0.05
    sdf = signed_distance(occ, res)
    I, J = np.meshgrid(np.arange(21), np.arange(31), indexing="ij")
    truth = res * np.hypot(I - 7, J - 12)
    truth[7, 12] = -res  # inside: minus the distance to the nearest free cell centre
    np.testing.assert_allclose(sdf, truth)


def test_sdf_negative_inside_obstacles():
    occ = np.zeros((20, 20), dtype=bool)
    occ[5:15, 5:15] = True
    sdf = signed_distance(occ, 0.1)
    assert sdf[10, 10] < 0 and sdf[0, 0] > 0


def test_gdf_goes_around_a_wall():
    res, n = 0.05, 61
    state = np.full((n, n), FREE)
    state[30, 20:41] = OCCUPIED  # wall across x = cell 30, y cells 20..40
    builder = LocalGridBuilder(N_BEAMS, 5.0, resolution=res, half_size=(n // 2) * res)
    assert builder.shape == (n, n)
    goal = (45, 30)
    f = builder.fields_from_state(state, builder.origin + res * np.array(goal))
    start = (15, 30)
    straight = res * math.hypot(goal[0] - start[0], goal[1] - start[1])
    assert f.gdf[start] > straight * 1.2
    # the free-space GDF of the same cells is close to the straight line (octile metric)
    free = geodesic_distance(np.ones((n, n)), goal, res)
    assert free[start] == pytest.approx(straight)
    # 0.75 m before the wall, slightly to its +y side, the descent direction leads around the +y end
    p = builder.origin + res * np.array([15.0, 33.0])
    d = f.gdf_descent(p[None, :])[0]
    assert d[1] > 0.5
    q = builder.origin + res * np.array([15.0, 27.0])
    assert f.gdf_descent(q[None, :])[0][1] < -0.5  # mirror image: around the -y end


def test_resolve_matches_least_squares():
    rng = np.random.default_rng(1)
    terms, rows, rhs = [], [], []
    for k in range(4):
        m = rng.integers(1, 4)
        J = rng.normal(size=(m, 3))
        L = rng.normal(size=(m, m))
        M = L @ L.T + 0.1 * np.eye(m)
        a = rng.normal(size=m)
        w = 0.5 + k
        terms.append(PolicyTerm(f"p{k}", a, J, M))
        S = np.linalg.cholesky(w * M)  # w M = S S^T: residual S^T (J x - a)
        rows.append(S.T @ J)
        rhs.append(S.T @ a)
    weights = {f"p{k}": 0.5 + k for k in range(4)}
    x_ls = np.linalg.lstsq(np.vstack(rows), np.concatenate(rhs), rcond=None)[0]
    np.testing.assert_allclose(resolve(terms, weights), x_ls, atol=1e-9)


def test_se2_log_inverts_exp():
    xi = np.array([0.3, -0.2, 0.8])
    np.testing.assert_allclose(se2_log(se2_exp(xi, 1.0)), xi, atol=1e-12)


def test_bad_input():
    agent = make_agent()
    obs = np.concatenate([np.full(N_BEAMS, 5.0), np.zeros(11)])
    obs[3] = np.nan
    with pytest.raises(InputError):
        agent.predict(obs, {"reference": Pose2D(1, 0, 0)})
    with pytest.raises(InputError):
        agent.predict(obs[:10], {"reference": Pose2D(1, 0, 0)})
    with pytest.raises(ValueError):
        RMPAgent(RECT, N_BEAMS, 5.0, LOW, HIGH, {"bogus": 1.0})


def test_for_env_unknown_preset():
    with pytest.raises(ValueError, match="preset"):
        RMPAgent.for_env(None, preset="reckless")


def test_control_point_radii_scale_with_the_footprint():
    agent = RMPAgent(RECT, N_BEAMS, 5.0, LOW, HIGH, PRESETS["aggressive"], clearance=0.02)
    centre, *corners = agent.control_points
    assert centre.radius == pytest.approx(0.15 + 0.02)  # half the 0.3 m width plus the clearance
    assert {tuple(np.round(c.position, 6)) for c in corners} == {tuple(v) for v in RECT}
    assert all(c.radius == pytest.approx(0.02) for c in corners)
    # the disks of the centre and the corners reach every side of the body
    explicit = RMPAgent(RECT, N_BEAMS, 5.0, LOW, HIGH, PRESETS["aggressive"], center_radius=0.35, corner_radius=0.36)
    assert [c.radius for c in explicit.control_points] == [0.35] + [0.36] * 4
    with pytest.raises(ValueError, match="clearance"):
        RMPAgent(RECT, N_BEAMS, 5.0, LOW, HIGH, PRESETS["aggressive"], clearance=-0.1)


def test_command_is_recomputed_at_rate_hz_and_held_between():
    agent = RMPAgent(RECT, N_BEAMS, 5.0, LOW, HIGH, PRESETS["aggressive"], control_dt=0.02, rate_hz=10.0)
    assert agent.hold_steps == 5
    free = np.concatenate([np.full(N_BEAMS, 5.0), np.zeros(11)])
    wall = np.concatenate([wall_ranges(0.5), np.zeros(11)])
    first, d0 = agent.predict(free, {"reference": Pose2D(1.0, 0.0, 0.0)})
    statuses = [d0.status]
    for _ in range(4):  # the world changed, but the held command stays until the next update
        a, d = agent.predict(wall, {"reference": Pose2D(0.0, 1.0, 0.0)})
        np.testing.assert_array_equal(a, first)
        assert d.solve_time is None and d.map_time is None
        statuses.append(d.status)
    a, d = agent.predict(wall, {"reference": Pose2D(0.0, 1.0, 0.0)})
    assert statuses == ["ok"] + ["held"] * 4 and d.status == "ok" and not np.allclose(a, first)
    assert len(agent.map_times) == 2
    agent.reset()
    again, d = agent.predict(free, {"reference": Pose2D(1.0, 0.0, 0.0)})
    assert d.status == "ok"
    np.testing.assert_allclose(again, first)


def test_translation_is_limited_to_the_speed_disk():
    agent = make_agent()
    obs = np.concatenate([np.full(N_BEAMS, 5.0), np.zeros(11)])
    action, diag = agent.predict(obs, {"reference": Pose2D(2.0, 2.0, 0.0)})  # diagonal goal: box corner
    assert np.hypot(*diag.acceleration[:2]) > 0.5
    assert np.hypot(action[0], action[1]) == pytest.approx(0.5)
    # the direction is kept
    np.testing.assert_allclose(
        action[:2] / np.hypot(*action[:2]), diag.acceleration[:2] / np.hypot(*diag.acceleration[:2])
    )
