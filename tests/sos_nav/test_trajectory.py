"""ReferenceTrajectory against independent truths: se2_exp screw motions, polyline geometry, hand-written files."""

from __future__ import annotations

import logging
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sos_nav.trajectory import INTERPOLATIONS, ReferenceTrajectory, _se2_log
from sos_safety import InputError, Pose2D, se2_exp


def wrapped(a):
    return (np.asarray(a, dtype=float) + math.pi) % (2.0 * math.pi) - math.pi


def assert_pose_close(got, want, tol=1e-9):
    got = np.asarray(got.as_array() if isinstance(got, Pose2D) else got, dtype=float)
    want = np.asarray(want.as_array() if isinstance(want, Pose2D) else want, dtype=float)
    np.testing.assert_allclose(got[..., :2], want[..., :2], atol=tol, rtol=0)
    np.testing.assert_allclose(wrapped(got[..., 2] - want[..., 2]), 0.0, atol=tol)


def screw_truth(start: Pose2D, twist, t: float) -> Pose2D:
    """Pose reached from ``start`` holding the body ``twist`` for ``t`` seconds (sos_safety.se2_exp)."""
    return start.compose(se2_exp(np.asarray(twist, dtype=float), t))


def constant_twist_trajectory(start: Pose2D, twist, times) -> ReferenceTrajectory:
    poses = [screw_truth(start, twist, t - times[0]).as_array() for t in times]
    return ReferenceTrajectory(times, poses)


def write(tmp_path, text, name="traj.csv"):
    path = tmp_path / name
    path.write_text(text)
    return path


finite = dict(allow_nan=False, allow_infinity=False)


# --------------------------------------------------------------------------------------------
# Interpolation
# --------------------------------------------------------------------------------------------
def test_sample_at_sample_times_returns_the_samples(rng):
    t = np.cumsum(rng.uniform(0.1, 1.0, size=12)) - 3.0
    poses = np.column_stack([rng.uniform(-5, 5, size=(12, 2)), rng.uniform(-10, 10, size=12)])
    traj = ReferenceTrajectory(t, poses)
    for ti, pose in zip(t, poses, strict=True):
        np.testing.assert_allclose(traj.sample(ti).as_array(), pose, atol=1e-12, rtol=0)
    np.testing.assert_allclose(traj.sample_many(t), poses, atol=1e-12, rtol=0)


@settings(max_examples=60, deadline=None)
@given(
    vx=st.floats(-2.0, 2.0, **finite),
    vy=st.floats(-2.0, 2.0, **finite),
    omega=st.floats(-3.0, 3.0, **finite),
    x0=st.floats(-10.0, 10.0, **finite),
    y0=st.floats(-10.0, 10.0, **finite),
    yaw0=st.floats(-math.pi, math.pi, **finite),
    n=st.integers(2, 6),
    fractions=st.lists(st.floats(0.0, 1.0, **finite), min_size=1, max_size=8),
)
def test_constant_twist_is_reproduced_between_sparse_samples(vx, vy, omega, x0, y0, yaw0, n, fractions):
    # Sparse samples, but less than pi of rotation between two of them (else the log is ambiguous).
    step = 0.9 if abs(omega) * 0.9 < math.pi - 0.05 else (math.pi - 0.05) / abs(omega)
    times = 1.5 + step * np.arange(n)
    start, twist = Pose2D(x0, y0, yaw0), (vx, vy, omega)
    traj = constant_twist_trajectory(start, twist, times)
    for f in fractions:
        tq = times[0] + f * (times[-1] - times[0])
        assert_pose_close(traj.sample(tq), screw_truth(start, twist, tq - times[0]), tol=1e-9)
    mid = times[0] + (np.arange(n - 1) + 0.37) * step
    assert_pose_close(traj.sample_many(mid), [screw_truth(start, twist, tq - times[0]).as_array() for tq in mid])
    np.testing.assert_allclose(traj.velocity(float(mid[-1])), twist, atol=1e-9)
    assert traj.length == pytest.approx(math.hypot(vx, vy) * (times[-1] - times[0]), abs=1e-9)
    assert traj.max_speed == pytest.approx(math.hypot(vx, vy), abs=1e-9)


@settings(max_examples=60, deadline=None)
@given(
    vx=st.floats(-3.0, 3.0, **finite),
    vy=st.floats(-3.0, 3.0, **finite),
    omega=st.floats(-3.1, 3.1, **finite),
)
def test_private_log_inverts_se2_exp(vx, vy, omega):
    np.testing.assert_allclose(_se2_log(se2_exp(np.array([vx, vy, omega]), 1.0)), [vx, vy, omega], atol=1e-9)


def test_log_small_angle_branch_matches_pure_translation():
    np.testing.assert_allclose(_se2_log(Pose2D(1.0, -2.0, 0.0)), [1.0, -2.0, 0.0], atol=1e-15)
    np.testing.assert_allclose(_se2_log(Pose2D(1.0, -2.0, 1e-12)), [1.0 + 1e-12, -2.0 - 0.5e-12, 1e-12], atol=1e-15)


def test_interpolation_across_the_wrap_takes_the_short_way():
    traj = ReferenceTrajectory([0.0, 1.0], [[0.0, 0.0, 3.1], [0.0, 0.0, -3.1]])
    # Short way: +0.0832 rad through pi; the long way would pass through 0.
    assert wrapped(traj.sample(0.5).yaw - math.pi) == pytest.approx(0.0, abs=1e-12)
    yaws = traj.sample_many(np.linspace(0.0, 1.0, 11))[:, 2]
    assert np.all(np.abs(wrapped(yaws)) > 3.09)
    np.testing.assert_allclose(traj.velocity(0.5), [0.0, 0.0, 2 * math.pi - 6.2], atol=1e-12)


def test_pure_rotation_and_pure_translation_segments():
    traj = ReferenceTrajectory([0.0, 2.0, 4.0], [[1.0, 1.0, 0.0], [1.0, 1.0, 1.0], [3.0, 1.0, 1.0]])
    assert_pose_close(traj.sample(1.0), Pose2D(1.0, 1.0, 0.5), tol=1e-12)
    # Second segment: world translation (2, 0) with constant yaw 1 -> straight line.
    assert_pose_close(traj.sample(3.0), Pose2D(2.0, 1.0, 1.0), tol=1e-12)
    assert traj.length == pytest.approx(2.0)
    assert traj.max_speed == pytest.approx(1.0)
    np.testing.assert_allclose(traj.velocity(1.0), [0.0, 0.0, 0.5], atol=1e-15)
    np.testing.assert_allclose(traj.velocity(3.0), [math.cos(1.0), -math.sin(1.0), 0.0], atol=1e-12)


def test_clamping_and_zero_velocity_outside_the_time_range():
    traj = constant_twist_trajectory(Pose2D(1.0, 2.0, 0.3), (1.0, 0.2, 0.5), [1.0, 2.0, 3.0])
    assert traj.sample(-100.0) == traj.start
    assert traj.sample(0.999) == traj.start
    assert traj.sample(3.001) == traj.end
    assert traj.sample(1e6) == traj.end
    np.testing.assert_array_equal(traj.sample_many([-5.0, 1e9]), [traj.poses[0], traj.poses[-1]])
    np.testing.assert_array_equal(traj.velocity(0.5), np.zeros(3))
    np.testing.assert_array_equal(traj.velocity(3.5), np.zeros(3))
    np.testing.assert_allclose(traj.velocity(3.0), [1.0, 0.2, 0.5], atol=1e-12)  # the end belongs to the range
    with pytest.raises(InputError, match="finite"):
        traj.sample(float("nan"))


def test_properties_and_shifted():
    traj = ReferenceTrajectory([0.5, 1.5, 3.5], [[0, 0, 0], [3, 4, 0], [3, 4, 2]])
    assert len(traj) == 3
    assert (traj.t0, traj.t_end, traj.duration) == (0.5, 3.5, 3.0)
    assert traj.start == Pose2D(0, 0, 0) and traj.end == Pose2D(3, 4, 2)
    np.testing.assert_array_equal(traj.positions, [[0, 0], [3, 4], [3, 4]])
    assert traj.length == pytest.approx(5.0)
    assert traj.max_speed == pytest.approx(5.0)
    moved = traj.shifted(-0.5)
    np.testing.assert_array_equal(moved.t, [0.0, 1.0, 3.0])
    np.testing.assert_array_equal(moved.poses, traj.poses)
    assert_pose_close(moved.sample(0.3), traj.sample(0.8), tol=1e-12)
    with pytest.raises(ValueError):
        traj.t[0] = 9.0  # read-only


def test_path_points_lie_on_the_screw_circle_and_are_evenly_spaced():
    twist = (1.0, 0.0, 0.5)  # radius 2 circle, centre 2 m to the robot's left
    start = Pose2D(0.0, 0.0, 0.0)
    traj = constant_twist_trajectory(start, twist, [0.0, 2.0, 4.0, 6.0])
    pts = traj.path_points(spacing=0.1)
    np.testing.assert_allclose(pts[0], [0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(pts[-1], traj.end.translation, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(pts - [0.0, 2.0], axis=1), 2.0, atol=1e-9)
    steps = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    assert np.all(steps <= 0.1 + 1e-9) and np.all(steps > 0.09)
    assert len(pts) == 3 * math.ceil(2.0 / 0.1) + 1
    with pytest.raises(InputError, match="spacing"):
        traj.path_points(0.0)


# --------------------------------------------------------------------------------------------
# from_path
# --------------------------------------------------------------------------------------------
def test_from_path_times_headings_and_constant_yaw_speed():
    pts = np.array([[0.0, 0.0], [3.0, 0.0], [3.0, 0.0], [3.0, 4.0], [0.0, 0.0]])  # one zero-length segment
    traj = ReferenceTrajectory.from_path(pts, speed=2.0, t0=1.0)
    np.testing.assert_array_equal(traj.positions, pts[[0, 1, 3, 4]])
    np.testing.assert_allclose(traj.t, 1.0 + np.array([0.0, 3.0, 7.0, 12.0]) / 2.0)
    np.testing.assert_allclose(traj.poses[:, 2], [0.0, math.pi / 2, math.atan2(-4, -3), math.atan2(-4, -3)])

    # Constant yaw: pure translations, so the trajectory is the polyline at exactly `speed`.
    flat = ReferenceTrajectory.from_path(pts, speed=2.0, yaw=np.full(5, 0.7))
    assert flat.length == pytest.approx(12.0, abs=1e-12)
    assert flat.max_speed == pytest.approx(2.0, abs=1e-12)
    assert_pose_close(flat.sample(0.75), Pose2D(1.5, 0.0, 0.7), tol=1e-12)
    assert np.ptp(np.linalg.norm(np.diff(flat.sample_many(np.linspace(0, 6, 61))[:, :2], axis=0), axis=1)) < 1e-9

    # A straight polyline with headings: also exactly the polyline.
    straight = ReferenceTrajectory.from_path([[0, 0], [1, 1], [3, 3]], speed=0.5)
    assert straight.length == pytest.approx(3 * math.sqrt(2))
    assert straight.max_speed == pytest.approx(0.5)
    np.testing.assert_allclose(straight.poses[:, 2], math.pi / 4)


def test_from_path_turning_headings_give_circular_arcs_through_the_vertices():
    # With the heading changing by theta over a chord L the screw is an arc of length L (theta/2) / sin(theta/2).
    traj = ReferenceTrajectory.from_path([[0, 0], [2, 0], [2, 2]], speed=1.0, start_yaw=0.3)
    theta = [math.pi / 2 - 0.3, 0.0]
    chords = [2.0, 2.0]
    arcs = [c * (th / 2) / math.sin(th / 2) if th else c for c, th in zip(chords, theta, strict=True)]
    assert traj.poses[0, 2] == 0.3
    assert traj.length == pytest.approx(sum(arcs), rel=1e-12)
    assert traj.max_speed == pytest.approx(max(arcs) / 2.0, rel=1e-12)


@pytest.mark.parametrize(
    ("points", "speed", "match"),
    [
        ([[1, 1], [1, 1]], 1.0, "2 distinct"),
        ([[1, 1]], 1.0, "2 distinct"),
        ([[0, 0], [1, 0]], 0.0, "speed"),
        ([[0, 0], [1, 0]], -1.0, "speed"),
        ([[0, 0, 0], [1, 0, 0]], 1.0, r"\(K, 2\)"),
        ([[0, 0], [np.nan, 0]], 1.0, "vertex 1"),
    ],
)
def test_from_path_errors(points, speed, match):
    with pytest.raises(InputError, match=match):
        ReferenceTrajectory.from_path(points, speed)


def test_from_path_yaw_shape_error():
    with pytest.raises(InputError, match=r"yaw must have shape \(3,\)"):
        ReferenceTrajectory.from_path([[0, 0], [1, 0], [2, 0]], 1.0, yaw=[0.0, 0.0])


# --------------------------------------------------------------------------------------------
# Constructor validation
# --------------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("t", "poses", "match"),
    [
        ([0, 1, 2], [[0, 0, 0], [1, 0, 0]], "3 samples but poses has 2"),
        ([0], [[0, 0, 0]], "at least 2"),
        ([0, 1], [[0, 0], [1, 0]], r"\(N, 3\)"),
        ([[0, 1]], [[0, 0, 0], [1, 0, 0]], r"\(N,\)"),
        ([0, 1, 2, 3], [[0, 0, 0], [1, 0, 0], [2, 0, 0], [3, np.nan, 0]], "sample 3: NaN in y"),
        ([0, 1, np.inf], [[0, 0, 0], [1, 0, 0], [2, 0, 0]], "sample 2: non-finite value inf in t"),
        ([0, 1.3, 1.2], [[0, 0, 0]] * 3, r"sample 2: time 1.2 s is not after the previous sample's 1.3 s"),
        ([0, 1, 1], [[0, 0, 0]] * 3, "sample 2: time 1.0 s is not after"),
        ("ab", [[0, 0, 0]] * 2, "numeric"),
    ],
)
def test_constructor_errors(t, poses, match):
    with pytest.raises(InputError, match=match):
        ReferenceTrajectory(t, poses)


# --------------------------------------------------------------------------------------------
# CSV
# --------------------------------------------------------------------------------------------
def test_csv_round_trip_is_exact(tmp_path, rng):
    t = np.cumsum(rng.uniform(1e-3, 1.0, size=20)) / 3.0
    poses = rng.normal(size=(20, 3)) * [7.0, 1e-5, 4.0]
    traj = ReferenceTrajectory(t, poses)
    path = traj.to_csv(tmp_path / "out.csv")
    assert path.read_text().splitlines()[0] == "t,x,y,yaw"
    back = ReferenceTrajectory.from_csv(path)
    assert back == traj
    np.testing.assert_array_equal(back.t, t)
    np.testing.assert_array_equal(back.poses, poses)
    assert ReferenceTrajectory.load(path) == traj


def test_csv_columns_in_any_order_with_comments_and_trailing_blank_lines(tmp_path):
    text = "# a scripted reference\n Yaw , X,T ,y\n0.5,1.0,0.0,2.0\n# pause\n0.25,3.0,2.5,4.0\n\n  \n"
    traj = ReferenceTrajectory.from_csv(write(tmp_path, text))
    np.testing.assert_array_equal(traj.t, [0.0, 2.5])
    np.testing.assert_array_equal(traj.poses, [[1.0, 2.0, 0.5], [3.0, 4.0, 0.25]])


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("t,x,yaw\n0,0,0\n1,1,0\n", r"line 1: missing column\(s\) y"),
        ("t,x,y,yaw,v\n0,0,0,0,1\n1,1,0,0,1\n", r"line 1: unexpected column\(s\) 'v'"),
        ("t,x,y,y\n0,0,0,0\n1,1,0,0\n", r"duplicated column\(s\) y"),
        ("t,x,y,yaw\n0,0,0,0\n1,nan,0,0\n", "line 3: NaN in x"),
        ("t,x,y,yaw\n# c\n0,0,0,0\n1,0,inf,0\n", "line 4: non-finite value inf in y"),
        ("t,x,y,yaw\n0,0,0,0\n1,0,abc,0\n", "line 3: y 'abc' is not a number"),
        ("t,x,y,yaw\n0,0,0,0\n1,0,,0\n", "line 3: y '' is not a number"),
        (
            "t,x,y,yaw\n0,0,0,0\n1.0,0,0,0\n# c\n2.0,0,0,0\n2.0,1,0,0\n",
            r"line 6: time 2.0 s is not after line 5's 2.0 s",
        ),
        ("t,x,y,yaw\n0,0,0,0\n2,0,0,0\n1,0,0,0\n", r"line 4: time 1.0 s is not after line 3's 2.0 s"),
        ("t,x,y,yaw\n0,0,0,0\n1,0,0\n", "line 3: expected 4 fields, got 3"),
        ("t,x,y,yaw\n0,0,0,0\n1,0,0,0,5\n", "line 3: expected 4 fields, got 5"),
        ("t,x,y,yaw\n0,0,0,0\n\n1,0,0,0\n", "line 3: blank line inside the data"),
        ("", "empty trajectory CSV"),
        ("\n\n# only comments\n", "empty trajectory CSV"),
        ("t,x,y,yaw\n", "header but no data rows"),
        ("t,x,y,yaw\n# c\n\n", "header but no data rows"),
        ("t,x,y,yaw\n0,0,0,0\n", "at least 2 data rows"),
    ],
)
def test_csv_errors_name_the_line(tmp_path, text, match):
    with pytest.raises(InputError, match=match):
        ReferenceTrajectory.from_csv(write(tmp_path, text))


def test_csv_missing_file(tmp_path):
    with pytest.raises(InputError, match="cannot read"):
        ReferenceTrajectory.from_csv(tmp_path / "nope.csv")


# --------------------------------------------------------------------------------------------
# numpy
# --------------------------------------------------------------------------------------------
def test_numpy_array_and_npy_path_use_x_y_yaw_t_order(tmp_path):
    arr = np.array([[1.0, 2.0, 0.1, 10.0], [3.0, 4.0, 0.2, 11.0], [5.0, 6.0, 0.3, 12.5]])
    traj = ReferenceTrajectory.from_numpy(arr)
    np.testing.assert_array_equal(traj.t, [10.0, 11.0, 12.5])
    np.testing.assert_array_equal(traj.poses, arr[:, :3])
    np.save(tmp_path / "traj.npy", arr)
    assert ReferenceTrajectory.from_numpy(tmp_path / "traj.npy") == traj
    assert ReferenceTrajectory.from_numpy(str(tmp_path / "traj.npy")) == traj
    assert ReferenceTrajectory.load(tmp_path / "traj.npy") == traj


@pytest.mark.parametrize(
    ("arr", "match"),
    [
        (np.zeros((3, 3)), r"expected an \(N, 4\) array with columns \(x, y, yaw, t\), got shape \(3, 3\)"),
        (np.zeros(4), r"columns \(x, y, yaw, t\)"),
        (np.array([[0, 0, 0, 0], [1, 0, np.nan, 1], [2, 0, 0, 2]]), "row 1: NaN in yaw"),
        (np.array([[0, 0, 0, 0], [1, 0, 0, 1], [2, 0, 0, 0.5]]), r"row 2: time 0.5 s is not after row 1's 1.0 s"),
        (np.zeros((1, 4)), "at least 2 rows"),
    ],
)
def test_numpy_errors(arr, match):
    with pytest.raises(InputError, match=match):
        ReferenceTrajectory.from_numpy(arr)


def test_npy_errors_name_the_file(tmp_path):
    np.save(tmp_path / "bad.npy", np.array([[0, 0, 0, 0], [np.inf, 1, 0, 1]]))
    with pytest.raises(InputError, match=r"bad.npy: row 1: non-finite value inf in x"):
        ReferenceTrajectory.from_numpy(tmp_path / "bad.npy")


def test_load_rejects_other_suffixes(tmp_path):
    with pytest.raises(InputError, match=r"'\.txt'.*\.csv or \.npy"):
        ReferenceTrajectory.load(tmp_path / "traj.txt")


# --------------------------------------------------------------------------------------------
# Interpolation modes
# --------------------------------------------------------------------------------------------
EXAMPLES = Path(__file__).resolve().parents[2] / "examples"

# Six corners of an office route, yaw = direction of the leg leaving each corner (the last keeps the last leg's).
OFFICE = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 8.0], [4.0, 8.0], [4.0, 14.0], [0.0, 14.0]])
OFFICE_LEGS = np.diff(OFFICE, axis=0)
OFFICE_HEADINGS = np.arctan2(OFFICE_LEGS[:, 1], OFFICE_LEGS[:, 0])
OFFICE_T = np.concatenate([[0.0], np.cumsum(np.hypot(*OFFICE_LEGS.T) / 0.5)])
OFFICE_POSES = np.column_stack([OFFICE, np.r_[OFFICE_HEADINGS, OFFICE_HEADINGS[-1]]])


def office_csv(tmp_path, yaws=None):
    yaws = OFFICE_POSES[:, 2] if yaws is None else yaws
    rows = [
        ",".join(repr(float(v)) for v in (t, x, y, yaw)) for t, (x, y), yaw in zip(OFFICE_T, OFFICE, yaws, strict=True)
    ]
    return write(tmp_path, "t,x,y,yaw\n" + "\n".join(rows) + "\n", name="office.csv")


def distance_to_polyline(points, vertices):
    """Distance of each point to the polyline through ``vertices`` (closed-form point-segment distance)."""
    a, b = vertices[:-1], vertices[1:]
    ab = b - a
    u = np.clip(np.einsum("mkj,kj->mk", points[:, None, :] - a, ab) / np.maximum(np.sum(ab * ab, axis=1), 1e-300), 0, 1)
    nearest = a + u[..., None] * ab
    return np.min(np.linalg.norm(points[:, None, :] - nearest, axis=2), axis=1)


@st.composite
def waypoints(draw, min_size=2, max_size=7):
    """Random timed waypoints; some rows repeat the previous position (turns in place)."""
    n = draw(st.integers(min_size, max_size))
    dts = draw(st.lists(st.floats(0.1, 3.0, **finite), min_size=n - 1, max_size=n - 1))
    t0 = draw(st.floats(-5.0, 5.0, **finite))
    rows = []
    for i in range(n):
        stay = i > 0 and draw(st.booleans()) and draw(st.booleans())
        x, y = rows[-1][:2] if stay else (draw(st.floats(-10, 10, **finite)), draw(st.floats(-10, 10, **finite)))
        rows.append((x, y, draw(st.floats(-4.0, 4.0, **finite))))
    return t0 + np.concatenate([[0.0], np.cumsum(dts)]), np.array(rows)


@settings(max_examples=60, deadline=None)
@given(wp=waypoints(), fractions=st.lists(st.floats(0.0, 1.0, exclude_max=True, **finite), min_size=1, max_size=6))
def test_linear_moves_on_the_chord_and_turns_the_short_way(wp, fractions):
    t, poses = wp
    traj = ReferenceTrajectory(t, poses, interpolation="linear")
    for i in range(len(t) - 1):
        for f in fractions:
            tq = t[i] + f * (t[i + 1] - t[i])
            f = (tq - t[i]) / (t[i + 1] - t[i])  # the fraction actually queried, after rounding
            if tq >= t[i + 1]:  # rounded onto the next sample: that is the next segment's start
                continue
            want_xy = (1 - f) * poses[i, :2] + f * poses[i + 1, :2]
            want_yaw = poses[i, 2] + f * wrapped(poses[i + 1, 2] - poses[i, 2])
            got = traj.sample(tq)
            np.testing.assert_allclose([got.x, got.y], want_xy, atol=1e-9, rtol=0)
            assert got.yaw == pytest.approx(want_yaw, abs=1e-9)  # the same unwrapped convention, not just mod 2 pi
            # Body twist: the world chord velocity seen from the yaw at tq, and the constant yaw rate.
            c, s = math.cos(want_yaw), math.sin(want_yaw)
            vw = (poses[i + 1, :2] - poses[i, :2]) / (t[i + 1] - t[i])
            want_v = [c * vw[0] + s * vw[1], -s * vw[0] + c * vw[1]]
            want_w = wrapped(poses[i + 1, 2] - poses[i, 2]) / (t[i + 1] - t[i])
            np.testing.assert_allclose(traj.velocity(tq), [*want_v, want_w], atol=1e-9, rtol=0)
    np.testing.assert_allclose(traj.sample_many(t), poses, atol=1e-12, rtol=0)  # the stored samples
    chords = np.linalg.norm(np.diff(poses[:, :2], axis=0), axis=1)
    assert traj.length == pytest.approx(float(np.sum(chords)), abs=1e-9)
    assert traj.max_speed == pytest.approx(float(np.max(chords / np.diff(t))), abs=1e-9)


def test_linear_and_heading_follow_the_office_polyline_where_screw_cuts_through_rooms():
    tq = np.linspace(OFFICE_T[0], OFFICE_T[-1], 3001)
    screw = ReferenceTrajectory(OFFICE_T, OFFICE_POSES)
    assert screw.interpolation == "screw"  # still the default
    off = distance_to_polyline(screw.sample_many(tq)[:, :2], OFFICE)
    # A quarter turn over a chord c bulges c / 2 * tan(pi / 8) off it: 2.07 m on the 10 m leg.
    assert np.max(off) == pytest.approx(10.0 / 2 * math.tan(math.pi / 8), rel=1e-4)
    for mode in ("linear", "heading"):
        traj = ReferenceTrajectory(OFFICE_T, OFFICE_POSES, interpolation=mode)
        np.testing.assert_allclose(distance_to_polyline(traj.sample_many(tq)[:, :2], OFFICE), 0.0, atol=1e-12)
        assert traj.length == pytest.approx(34.0, abs=1e-12)
        assert traj.max_speed == pytest.approx(0.5, abs=1e-12)
        pts = traj.path_points(0.25)
        np.testing.assert_allclose(distance_to_polyline(pts, OFFICE), 0.0, atol=1e-12)
        steps = np.linalg.norm(np.diff(pts, axis=0), axis=1)
        assert np.all(steps <= 0.25 + 1e-9) and len(pts) == 34 * 4 + 1
        for v in OFFICE:  # the corners are on the path (chords, not arcs)
            assert np.min(np.linalg.norm(pts - v, axis=1)) < 1e-12


def test_heading_faces_the_chord_and_says_what_it_returns_at_sample_times():
    t = [0.0, 2.0, 3.0, 5.0]
    # Leg 0 up-right, a turn in place at (2, 2) from 0.3 to -2.9 (short way through pi), leg 2 to the left.
    poses = [[0.0, 0.0, 1.0], [2.0, 2.0, 0.3], [2.0, 2.0, -2.9], [-1.0, 2.0, 0.5]]
    traj = ReferenceTrajectory(t, poses, interpolation="heading")
    leg0, leg2 = math.atan2(2.0, 2.0), math.atan2(0.0, -3.0)
    for tq in np.linspace(0.01, 1.99, 9):
        got = traj.sample(tq)
        assert wrapped(got.yaw - leg0) == pytest.approx(0.0, abs=1e-12)
        np.testing.assert_allclose([got.x, got.y], [tq, tq], atol=1e-12)
        np.testing.assert_allclose(traj.velocity(tq), [2 * math.sqrt(2) / 2.0, 0.0, 0.0], atol=1e-12)
    turn = wrapped(-2.9 - 0.3)
    assert turn > 0  # the short way: +3.08 rad
    assert_pose_close(traj.sample(2.5), Pose2D(2.0, 2.0, 0.3 + 0.5 * turn), tol=1e-12)
    np.testing.assert_allclose(traj.velocity(2.5), [0.0, 0.0, turn], atol=1e-12)
    for tq in np.linspace(3.01, 4.99, 9):
        assert wrapped(traj.sample(tq).yaw - leg2) == pytest.approx(0.0, abs=1e-12)
    # The documented poses at the sample times: stored first pose, then the start of the segment beginning
    # there (heading of a moving one, stored yaw of a turn in place), and the stored last pose.
    assert traj.sample(0.0) == Pose2D(0.0, 0.0, 1.0)
    assert_pose_close(traj.sample(2.0), Pose2D(2.0, 2.0, 0.3), tol=0.0)  # segment 1 turns in place
    assert_pose_close(traj.sample(3.0), Pose2D(2.0, 2.0, leg2), tol=1e-15)  # segment 2 moves
    assert traj.sample(5.0) == Pose2D(-1.0, 2.0, 0.5)
    assert traj.sample(-1.0) == traj.start and traj.sample(9.0) == traj.end
    np.testing.assert_allclose(traj.velocity(0.0), [math.sqrt(2), 0.0, 0.0], atol=1e-12)  # the heading, at t0
    # The yaw jumps at t0 (1.0 -> pi/4), at the corner (pi/4 -> 0.3 at t = 2) and at t_end (pi -> 0.5).
    eps = 1e-9
    jumps = [traj.sample(x + eps).yaw - traj.sample(x - eps).yaw for x in (0.0, 2.0, 5.0)]
    np.testing.assert_allclose(wrapped(jumps), wrapped([leg0 - 1.0, 0.3 - leg0, 0.5 - leg2]), atol=1e-6)
    assert traj.length == pytest.approx(2 * math.sqrt(2) + 3.0)


def test_modes_are_stored_kept_compared_and_shown(tmp_path):
    t, poses = OFFICE_T, OFFICE_POSES
    csv_path = ReferenceTrajectory(t, poses).to_csv(tmp_path / "o.csv")
    np.save(tmp_path / "o.npy", np.column_stack([poses, t]))
    for mode in INTERPOLATIONS:
        traj = ReferenceTrajectory(t, poses, interpolation=mode)
        assert traj.interpolation == mode
        assert f"interpolation {mode!r}" in repr(traj)
        assert traj.shifted(1.0).interpolation == mode
        assert ReferenceTrajectory.from_csv(csv_path, interpolation=mode) == traj
        assert ReferenceTrajectory.from_numpy(np.column_stack([poses, t]), interpolation=mode) == traj
        assert ReferenceTrajectory.load(csv_path, interpolation=mode) == traj
        assert ReferenceTrajectory.load(tmp_path / "o.npy", interpolation=mode) == traj
        assert ReferenceTrajectory.from_path(OFFICE, 0.5, interpolation=mode).interpolation == mode
    assert ReferenceTrajectory.load(csv_path).interpolation == "screw"
    # Same samples, different mode: different trajectories.
    assert ReferenceTrajectory(t, poses, interpolation="linear") != ReferenceTrajectory(t, poses)
    assert ReferenceTrajectory(t, poses, interpolation="linear") != ReferenceTrajectory(
        t, poses, interpolation="heading"
    )


def test_from_path_in_heading_mode_is_the_polyline_facing_forward():
    traj = ReferenceTrajectory.from_path(OFFICE, 0.5, interpolation="heading")
    tq = np.linspace(traj.t0, traj.t_end, 1001)
    got = traj.sample_many(tq)
    np.testing.assert_allclose(distance_to_polyline(got[:, :2], OFFICE), 0.0, atol=1e-12)
    leg = np.clip(np.searchsorted(traj.t, tq, side="right") - 1, 0, 4)
    np.testing.assert_allclose(wrapped(got[:, 2] - OFFICE_HEADINGS[leg]), 0.0, atol=1e-12)


@pytest.mark.parametrize("bad", ["Linear", "chord", "", None, 1])
def test_unknown_interpolation_is_refused_everywhere(tmp_path, bad):
    csv_path = ReferenceTrajectory(OFFICE_T, OFFICE_POSES).to_csv(tmp_path / "o.csv")
    calls = [
        lambda: ReferenceTrajectory(OFFICE_T, OFFICE_POSES, interpolation=bad),
        lambda: ReferenceTrajectory.from_csv(csv_path, interpolation=bad),
        lambda: ReferenceTrajectory.from_numpy(np.column_stack([OFFICE_POSES, OFFICE_T]), interpolation=bad),
        lambda: ReferenceTrajectory.load(csv_path, interpolation=bad),
        lambda: ReferenceTrajectory.from_path(OFFICE, 0.5, interpolation=bad),
    ]
    for call in calls:
        with pytest.raises(InputError, match=r"interpolation must be one of 'screw', 'linear', 'heading', got"):
            call()


# --------------------------------------------------------------------------------------------
# resampled
# --------------------------------------------------------------------------------------------
@settings(max_examples=60, deadline=None)
@given(
    wp=waypoints(),
    spacing=st.floats(0.05, 5.0, **finite),
    mode=st.sampled_from(INTERPOLATIONS),
    queries=st.lists(st.floats(0.0, 1.0, **finite), min_size=1, max_size=20),
)
def test_spacing_only_resampling_changes_nothing_but_the_sample_count(wp, spacing, mode, queries):
    t, poses = wp
    traj = ReferenceTrajectory(t, poses, interpolation=mode)
    dense = traj.resampled(spacing=spacing, yaw_step=0.1)
    assert dense.interpolation == mode
    # The original samples are kept, exactly.
    kept = np.searchsorted(dense.t, t)
    np.testing.assert_array_equal(dense.t[kept], t)
    np.testing.assert_array_equal(dense.poses[kept], poses)
    # Same poses at every time: random ones, the old and the new sample times, outside the range.
    span = t[-1] - t[0]
    tq = np.concatenate([t[0] + np.asarray(queries) * span, t, dense.t, [t[0] - 1.0, t[-1] + 1.0]])
    a, b = traj.sample_many(tq), dense.sample_many(tq)
    np.testing.assert_allclose(b[:, :2], a[:, :2], atol=1e-9, rtol=0)
    np.testing.assert_allclose(b[:, 2], a[:, 2], atol=1e-9, rtol=0)  # not only mod 2 pi
    assert dense.length == pytest.approx(traj.length, abs=1e-9)
    # At most `spacing` along the path and `yaw_step` of turn between consecutive samples.
    seg_len = np.array([ReferenceTrajectory(dense.t[k : k + 2], dense.poses[k : k + 2], interpolation=mode).length
                        for k in range(len(dense) - 1)])  # fmt: skip
    assert np.all(seg_len <= spacing + 1e-9)
    if mode != "heading":
        assert np.all(np.abs(wrapped(np.diff(dense.poses[:, 2]))) <= 0.1 + 1e-9)


def test_spacing_in_linear_mode_inserts_evenly_spaced_points_on_each_leg():
    traj = ReferenceTrajectory([0.0, 1.0, 3.0], [[0, 0, 0], [1, 0, 0], [1, 0, 1.0]], interpolation="linear")
    dense = traj.resampled(spacing=0.3)
    # ceil(1 / 0.3) = 4 pieces on the leg, ceil(1.0 / 0.1) = 10 on the turn in place.
    np.testing.assert_allclose(dense.t, np.r_[np.arange(5) / 4, 1.0 + 2.0 * np.arange(1, 11) / 10], atol=1e-15)
    np.testing.assert_allclose(dense.poses[:5, 0], np.arange(5) / 4, atol=1e-15)
    np.testing.assert_allclose(dense.poses[4:, 2], np.arange(11) / 10, atol=1e-15)


@settings(max_examples=60, deadline=None)
@given(
    wp=waypoints(),
    speed=st.floats(0.1, 3.0, **finite),
    yaw_rate=st.floats(0.2, 3.0, **finite),
    mode=st.sampled_from(("linear", "screw")),
)
def test_speed_retiming_drives_every_moving_segment_at_that_speed(wp, speed, yaw_rate, mode):
    t, poses = wp
    traj = ReferenceTrajectory(t, poses, interpolation=mode)
    still = np.linalg.norm(np.diff(poses[:, :2], axis=0), axis=1) <= 1e-9
    turns = np.abs(wrapped(np.diff(poses[:, 2])))[still]
    if np.all(still) and np.all(turns <= 1e-9):
        with pytest.raises(InputError, match="neither moves nor turns"):
            traj.resampled(speed=speed)
        return
    timed = traj.resampled(speed=speed, yaw_rate=yaw_rate)
    assert timed.interpolation == mode and timed.t0 == traj.t0
    np.testing.assert_array_equal(timed.end.as_array(), poses[-1])
    moving_time = turning_time = 0.0
    for k in range(len(timed) - 1):
        a, b = timed.t[k], timed.t[k + 1]
        chord = float(np.linalg.norm(timed.poses[k + 1, :2] - timed.poses[k, :2]))
        dyaw = abs(float(wrapped(timed.poses[k + 1, 2] - timed.poses[k, 2])))
        ulps = 8 * np.spacing(max(abs(a), abs(b)))  # rounding of the times themselves
        # |dp/dt| and |dyaw/dt| by finite differences over many small steps inside the segment (a sub-arc's
        # chord is its length to 1e-7); only where the segment is long enough for rounding not to dominate.
        tq = np.linspace(a, b, 2001)[1:-1]
        p = timed.sample_many(tq)
        v = np.linalg.norm(np.diff(p[:, :2], axis=0), axis=1) / np.diff(tq)
        w = np.abs(wrapped(np.diff(p[:, 2]))) / np.diff(tq)
        if chord > 1e-9:  # moving
            if mode == "linear":
                assert b - a == pytest.approx(chord / speed, rel=1e-9, abs=ulps)
            assert chord / speed <= (b - a) * (1 + 1e-9) + ulps  # an arc is at least its chord
            if chord > 1e-3:
                np.testing.assert_allclose(v, speed, rtol=1e-6)
            moving_time += b - a
        else:  # a turn in place, at yaw_rate
            assert b - a == pytest.approx(dyaw / yaw_rate, rel=1e-9, abs=ulps)
            if dyaw > 1e-3:
                np.testing.assert_allclose(v, 0.0, atol=1e-9)
                np.testing.assert_allclose(w, yaw_rate, rtol=1e-6)
            turning_time += b - a
    assert moving_time == pytest.approx(traj.length / speed, rel=1e-9)
    # Turns in place of the original are timed at yaw_rate; pauses (same pose twice) disappear.
    assert turning_time == pytest.approx(float(np.sum(turns[turns > 1e-9])) / yaw_rate, rel=1e-9, abs=1e-12)
    # Geometry unchanged: the same samples in order (a pause's second sample dropped, the end pose kept).
    j = 0
    for pose in timed.poses[:-1]:
        while not np.array_equal(poses[j], pose):
            # Skipped: the end of a pause, the same pose as the one before.
            assert np.linalg.norm(poses[j, :2] - poses[j - 1, :2]) <= 1e-9
            assert abs(wrapped(poses[j, 2] - poses[j - 1, 2])) <= 1e-9
            j += 1
        j += 1
    assert timed.length == pytest.approx(traj.length, abs=1e-9)


@settings(max_examples=40, deadline=None)
@given(wp=waypoints(), speed=st.floats(0.1, 3.0, **finite), yaw_rate=st.floats(0.2, 3.0, **finite))
def test_speed_in_heading_mode_makes_the_yaw_continuous(wp, speed, yaw_rate):
    t, poses = wp
    traj = ReferenceTrajectory(t, poses, interpolation="heading")
    if traj.length <= 1e-9 * (len(t) - 1) and np.all(np.abs(wrapped(np.diff(poses[:, 2]))) <= 1e-9):
        return  # nothing to drive (the error is tested elsewhere)
    timed = traj.resampled(speed=speed, yaw_rate=yaw_rate)
    tq = np.linspace(timed.t0 - 0.5, timed.t_end + 0.5, 4001)
    dt = tq[1] - tq[0]
    p = timed.sample_many(tq)
    # No yaw jump anywhere: no step turns faster than yaw_rate.
    assert np.max(np.abs(wrapped(np.diff(p[:, 2])))) <= yaw_rate * dt * (1 + 1e-9) + 1e-9
    # Still the same polyline, at `speed` or standing still (steps that straddle no sample time).
    assert np.max(distance_to_polyline(p[:, :2], poses[:, :2])) < 1e-9
    v = np.linalg.norm(np.diff(p[:, :2], axis=0), axis=1) / dt
    inside = np.searchsorted(timed.t, tq[:-1], side="right") == np.searchsorted(timed.t, tq[1:], side="left")
    assert np.all(((v < 1e-6) | (np.abs(v - speed) < 1e-6 * speed))[inside])
    assert timed.sample(timed.t0) == traj.start and timed.end == traj.end
    assert timed.length == pytest.approx(traj.length, abs=1e-9)


def test_speed_in_heading_mode_turns_in_place_at_each_corner():
    start_yaw, end_yaw = -1.0, 2.0  # stored first / last yaws that differ from the first / last heading
    yaws = np.r_[start_yaw, OFFICE_HEADINGS[1:], end_yaw]
    traj = ReferenceTrajectory(OFFICE_T, np.column_stack([OFFICE, yaws]), interpolation="heading")
    speed, yaw_rate = 0.4, 0.8
    timed = traj.resampled(speed=speed, yaw_rate=yaw_rate)
    assert timed.interpolation == "heading"
    # Turns: at t0 to the first heading, at each of the 4 corners, and at the end to the stored yaw.
    headings = np.r_[start_yaw, OFFICE_HEADINGS, end_yaw]
    turns = np.abs(wrapped(np.diff(headings)))
    assert timed.duration == pytest.approx(34.0 / speed + float(np.sum(turns)) / yaw_rate, rel=1e-12)
    assert len(timed) == len(OFFICE) + 6
    # Dense samples: the yaw is now continuous (no step beyond yaw_rate * dt) and the speed is 0 or `speed`.
    tq = np.linspace(timed.t0 - 1.0, timed.t_end + 1.0, 40001)
    p = timed.sample_many(tq)
    dt = tq[1] - tq[0]
    assert np.max(np.abs(wrapped(np.diff(p[:, 2])))) <= yaw_rate * dt * (1 + 1e-9)
    v = np.linalg.norm(np.diff(p[:, :2], axis=0), axis=1) / dt
    inside = np.searchsorted(timed.t, tq[:-1], side="right") == np.searchsorted(timed.t, tq[1:], side="left")
    assert np.all(((v < 1e-9) | (np.abs(v - speed) < 1e-6))[inside])  # steps not straddling a sample time
    np.testing.assert_allclose(distance_to_polyline(p[:, :2], OFFICE), 0.0, atol=1e-12)
    # While moving the robot faces along the leg it is on; it turns only at the corners.
    moving = np.r_[(v > 1e-9) & inside, False]
    leg = np.argmin([distance_to_polyline(p[moving, :2], OFFICE[i : i + 2]) for i in range(5)], axis=0)
    np.testing.assert_allclose(wrapped(p[moving, 2] - OFFICE_HEADINGS[leg]), 0.0, atol=1e-9)
    assert timed.sample(timed.t0) == traj.start and timed.end == traj.end
    # And spacing on top keeps all of this.
    dense = timed.resampled(spacing=0.5)
    np.testing.assert_allclose(dense.sample_many(tq), p, atol=1e-9)


def test_resampled_keeps_the_mode_and_validates_its_arguments():
    traj = ReferenceTrajectory(OFFICE_T, OFFICE_POSES, interpolation="linear")
    assert traj.resampled(spacing=1.0, speed=1.0).interpolation == "linear"
    with pytest.raises(InputError, match=r"spacing \(m\) and/or speed \(m/s\)"):
        traj.resampled()
    for kwargs, match in [
        ({"spacing": 0.0}, "spacing must be > 0 m, got 0.0"),
        ({"spacing": -1.0}, "spacing must be > 0 m"),
        ({"speed": -0.5}, "speed must be > 0 m/s, got -0.5"),
        ({"speed": float("nan")}, "speed must be finite"),
        ({"speed": "fast"}, "speed must be a real number"),
        ({"speed": 1.0, "yaw_rate": 0.0}, "yaw_rate must be > 0 rad/s"),
        ({"spacing": 1.0, "yaw_step": -0.1}, "yaw_step must be > 0 rad"),
        ({"spacing": 1e-12}, "would make"),
    ]:
        with pytest.raises(InputError, match=match):
            traj.resampled(**kwargs)
    pause = ReferenceTrajectory([0.0, 1.0], [[1.0, 1.0, 0.5], [1.0, 1.0, 0.5]])
    with pytest.raises(InputError, match="neither moves nor turns"):
        pause.resampled(speed=1.0)


def test_speed_drops_pauses_and_keeps_the_stored_end_pose():
    poses = [[0, 0, 0], [2, 0, 0], [2, 0, 0], [2, 0, 1.0], [2, 0, 1.0]]
    traj = ReferenceTrajectory([0, 1, 5, 6, 9], poses, interpolation="linear")
    timed = traj.resampled(speed=0.5, yaw_rate=0.25)
    np.testing.assert_allclose(timed.t, [0.0, 4.0, 8.0], atol=1e-15)
    np.testing.assert_array_equal(timed.poses, np.array(poses)[[0, 1, 4]])


# --------------------------------------------------------------------------------------------
# check_waypoints
# --------------------------------------------------------------------------------------------
def warnings_of(caplog):
    return [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING and r.name == "sos_nav.trajectory"]


def test_sparse_corner_waypoints_warn_about_the_screw_arcs(tmp_path, caplog):
    path = office_csv(tmp_path)
    with caplog.at_level(logging.WARNING, logger="sos_nav.trajectory"):
        traj = ReferenceTrajectory.from_csv(path)
    (message,) = warnings_of(caplog)  # one collapsed message for the four bent legs
    assert message.startswith(f"{path}: ")
    # The 10 m first leg turns by pi/2: arc c (pi/4) / sin(pi/4), bulge c / 2 tan(pi/8); data start on line 2.
    arc, bulge = 10.0 * (math.pi / 4) / math.sin(math.pi / 4), 5.0 * math.tan(math.pi / 8)
    assert f"lines 2-3: yaw turns 90 deg, arc {arc:.3g} m for a chord of 10 m, up to {bulge:.3g} m off it" in message
    assert "4 segments" in message and "and 1 more" in message
    assert 'interpolation="linear"' in message and "--interpolate linear" in message
    # The bulge it reports is the one sampled from the trajectory.
    tq = np.linspace(OFFICE_T[0], OFFICE_T[1], 20001)
    assert np.max(np.abs(traj.sample_many(tq)[:, 1])) == pytest.approx(bulge, rel=1e-6)
    # check_waypoints names 0-based samples, logs and returns the same findings.
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="sos_nav.trajectory"):
        found = traj.check_waypoints()
    assert len(found) == 1 and "samples 0-1: yaw turns 90 deg" in found[0]
    assert warnings_of(caplog) == found
    # from_numpy names the rows; the straight modes have nothing to say.
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="sos_nav.trajectory"):
        ReferenceTrajectory.from_numpy(np.column_stack([OFFICE_POSES, OFFICE_T]))
    assert "rows 0-1: yaw turns 90 deg" in warnings_of(caplog)[0]
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="sos_nav.trajectory"):
        for mode in ("linear", "heading"):
            assert ReferenceTrajectory.load(path, interpolation=mode).check_waypoints() == []
    assert warnings_of(caplog) == []


def test_a_single_bent_segment_is_named_alone():
    traj = ReferenceTrajectory([0.0, 10.0], [[0.0, 0.0, 0.0], [4.0, 0.0, math.pi - 0.01]])
    (message,) = traj.check_waypoints()
    assert "makes a segment" in message and "samples 0-1: yaw turns 179 deg" in message and "more" not in message


def test_degree_yaws_warn(tmp_path, caplog):
    path = office_csv(tmp_path, yaws=np.degrees(OFFICE_POSES[:, 2]))
    with caplog.at_level(logging.WARNING, logger="sos_nav.trajectory"):
        ReferenceTrajectory.load(path, interpolation="linear")
    (message,) = warnings_of(caplog)
    assert "yaw must be in radians; values up to 180 (line 4) look like degrees" in message
    assert message.startswith(str(path))
    # Exactly 2 pi is still radians.
    assert ReferenceTrajectory([0, 1], [[0, 0, 0], [1, 0, 2 * math.pi]], interpolation="linear").check_waypoints() == []


def test_dense_smooth_trajectories_do_not_warn(caplog):
    with caplog.at_level(logging.WARNING, logger="sos_nav.trajectory"):
        planned = ReferenceTrajectory.load(EXAMPLES / "forest_seed3_planned.csv")
        straight = ReferenceTrajectory.load(EXAMPLES / "forest_seed3_straight.csv")
    assert warnings_of(caplog) == []
    assert planned.check_waypoints() == [] and straight.check_waypoints() == []
    # A 2 m radius circle sampled every 0.1 s at 1 m/s: the screw is exact and hugs the chords.
    circle = constant_twist_trajectory(Pose2D(0.0, 0.0, 0.0), (1.0, 0.0, 0.5), np.arange(0.0, 12.0, 0.1))
    assert circle.check_waypoints() == []
