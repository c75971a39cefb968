"""ReferenceTrajectory against independent truths: se2_exp screw motions, polyline geometry, hand-written files."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sos_nav.trajectory import ReferenceTrajectory, _se2_log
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
