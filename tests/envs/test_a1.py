"""Unitree A1 trot controller: kinematics against PyBullet, the stance QP against an independent
solver, and short closed-loop walking/standing checks."""

from __future__ import annotations

import numpy as np
import pybullet as p
import pytest
from scipy.optimize import minimize

from envs.a1 import A1Robot, A1Simulation, StanceForceQP, TrotScheduler, wrench_matrix
from envs.a1.kinematics import foot_jacobians, foot_positions_hip, foot_positions_trunk, inverse_kinematics


@pytest.fixture(scope="module")
def robot():
    client = p.connect(p.DIRECT)
    yield A1Robot(client)
    p.disconnect(client)


def _random_angles(robot, rng, n):
    return rng.uniform(robot.joint_lower, robot.joint_upper, size=(n, 12))


def test_robot_reads_urdf(robot):
    assert robot.mass == pytest.approx(12.458, abs=0.01)
    np.testing.assert_allclose(robot.torque_limits, np.tile([20.0, 55.0, 55.0], 4))
    np.testing.assert_allclose(robot.joint_lower[:3], [-0.802851455917, -1.0471975512, -2.69653369433])
    names = [p.getJointInfo(robot.body, j, physicsClientId=robot.client)[1].decode() for j in robot.joint_ids]
    assert names[:3] == ["FR_hip_joint", "FR_upper_joint", "FR_lower_joint"] and names[-1] == "RL_lower_joint"
    inertia = robot.inertia_body
    assert np.allclose(inertia, inertia.T) and np.all(np.linalg.eigvalsh(inertia) > 0)


def test_forward_kinematics_matches_pybullet(robot, rng):
    for q in _random_angles(robot, rng, 5):
        robot.reset(joint_angles=q)
        st = robot.read_state()
        links = p.getLinkStates(
            robot.body, robot.toe_link_ids, computeForwardKinematics=1, physicsClientId=robot.client
        )
        toes_world = np.array([s[4] for s in links])
        toes_trunk = (toes_world - st.origin) @ st.R
        np.testing.assert_allclose(foot_positions_trunk(st.q), toes_trunk, atol=1e-6)


def test_jacobian_matches_pybullet(robot, rng):
    """Against p.calculateJacobian (for a floating base PyBullet expresses it in the base frame)
    and against central differences of the toe positions from getLinkStates."""
    for q in _random_angles(robot, rng, 4):
        yaw = float(rng.uniform(-3, 3))
        robot.reset(joint_angles=q, yaw=yaw)
        st = robot.read_state()
        J = foot_jacobians(st.q)
        for leg, link in enumerate(robot.toe_link_ids):
            lin, _ = p.calculateJacobian(
                robot.body, link, [0, 0, 0], st.q.tolist(), [0.0] * 12, [0.0] * 12, physicsClientId=robot.client
            )
            np.testing.assert_allclose(np.array(lin)[:, 6 + 3 * leg : 9 + 3 * leg], J[leg], atol=1e-9)
        h = 1e-3
        J_fd = np.zeros((4, 3, 3))
        for k in range(12):
            toes = []
            for sign in (1, -1):
                dq = q.copy()
                dq[k] += sign * h
                robot.reset(joint_angles=dq, yaw=yaw)
                links = p.getLinkStates(
                    robot.body, robot.toe_link_ids, computeForwardKinematics=1, physicsClientId=robot.client
                )
                base = robot.read_state()
                toes.append((np.array([s[4] for s in links]) - base.origin) @ base.R)
            J_fd[k // 3, :, k % 3] = ((toes[0] - toes[1]) / (2 * h))[k // 3]
        np.testing.assert_allclose(J_fd, J, atol=1e-4)


def test_inverse_kinematics_round_trip(rng):
    """On the working branch (toe below the thigh joint, knee bent backwards)."""
    q = np.stack([rng.uniform(-0.5, 0.5, 400), rng.uniform(-0.5, 1.5, 400), rng.uniform(-2.6, -0.95, 400)], axis=1)
    z0 = -0.2 * np.cos(q[:, 1]) - 0.2 * np.cos(q[:, 1] + q[:, 2])
    q = q[z0 < -0.05][:40].reshape(10, 4, 3)
    for qi in q:
        np.testing.assert_allclose(inverse_kinematics(foot_positions_hip(qi)), qi, atol=1e-7)
    with pytest.raises(ValueError, match="finite"):
        inverse_kinematics(np.full((4, 3), np.nan))


def _feet():
    return np.array([[0.18, -0.13, -0.26], [0.18, 0.13, -0.26], [-0.19, -0.13, -0.26], [-0.19, 0.13, -0.26]])


def test_qp_reproduces_feasible_wrench():
    r = _feet()
    f_true = np.array([[1.0, 2.0, 30.0], [-2.0, 1.0, 35.0], [3.0, -1.0, 28.0], [0.5, 0.5, 32.0]])
    b = wrench_matrix(r) @ f_true.reshape(12)
    qp = StanceForceQP(alpha=0.0, weights=np.ones(6))
    f = qp.solve(r, np.ones(4, dtype=bool), b)
    np.testing.assert_allclose(wrench_matrix(r) @ f.reshape(12), b, atol=1e-5)
    # Hand-computed case: two diagonal feet symmetric about the COM, pure weight support.
    contacts = np.array([True, False, False, True])
    f = StanceForceQP(alpha=0.0).solve(
        np.array([[0.2, -0.1, -0.25], r[1], r[2], [-0.2, 0.1, -0.25]]), contacts, np.array([0, 0, 100.0, 0, 0, 0])
    )
    np.testing.assert_allclose(f, [[0, 0, 50], [0, 0, 0], [0, 0, 0], [0, 0, 50]], atol=1e-5)


def test_qp_respects_constraints_and_matches_independent_solver(rng):
    qp = StanceForceQP(mu=0.5, f_min=5.0, f_max=60.0, alpha=1e-3)
    r = _feet()
    for _ in range(4):
        contacts = rng.random(4) < 0.75
        contacts[rng.integers(4)] = True
        b = np.concatenate([rng.normal(0, 40, 2), [rng.uniform(50, 250)], rng.normal(0, 10, 3)])
        f = qp.solve(r, contacts, b)
        assert np.all(f[~contacts] == 0.0)
        fs = f[contacts]
        tol = 1e-5
        assert np.all(np.abs(fs[:, 0]) <= 0.5 * fs[:, 2] + tol) and np.all(np.abs(fs[:, 1]) <= 0.5 * fs[:, 2] + tol)
        assert np.all(fs[:, 2] >= 5.0 - tol) and np.all(fs[:, 2] <= 60.0 + tol)
        # Independent check: SLSQP on the same objective and constraints.
        A = wrench_matrix(r[contacts])
        S = qp.weights
        n = int(contacts.sum())

        def cost(x, A=A, b=b, S=S):
            e = A @ x - b
            return e @ (S * e) + qp.alpha * x @ x

        cons = []
        for i in range(n):
            for k in (0, 1):
                for sgn in (1, -1):
                    cons.append(
                        {"type": "ineq", "fun": lambda x, i=i, k=k, s=sgn: 0.5 * x[3 * i + 2] - s * x[3 * i + k]}
                    )
        bounds = [(None, None), (None, None), (5.0, 60.0)] * n
        x0 = np.tile([0.0, 0.0, 30.0], n)
        ref = minimize(
            cost, x0, bounds=bounds, constraints=cons, method="SLSQP", options={"ftol": 1e-12, "maxiter": 500}
        )
        assert cost(fs.reshape(-1)) <= ref.fun * (1 + 1e-4) + 1e-6


def test_qp_rejects_bad_input():
    with pytest.raises(ValueError):
        StanceForceQP(mu=-1)
    with pytest.raises(ValueError, match="finite"):
        StanceForceQP().solve(_feet(), np.ones(4, dtype=bool), np.full(6, np.nan))


def test_gait_schedule():
    gait = TrotScheduler(stance_time=0.3, duty=0.6, stand_up_time=0.1)
    dt = 0.002
    for _ in range(60):
        st = gait.update(dt, walk=False)
    assert st.mode.value == "stand" and st.contacts.all()
    contacts = []
    for _ in range(500):
        contacts.append(gait.update(dt, walk=True).contacts)
    contacts = np.array(contacts)
    np.testing.assert_array_equal(contacts[:, 0], contacts[:, 3])  # FR with RL
    np.testing.assert_array_equal(contacts[:, 1], contacts[:, 2])  # FL with RR
    assert contacts.mean(axis=0) == pytest.approx(0.6, abs=0.01)
    assert not np.any(~contacts[:, 0] & ~contacts[:, 1])  # never a flight phase
    for _ in range(200):
        st = gait.update(dt, walk=False)
    assert st.mode.value == "stand" and st.contacts.all()


def test_command_validation():
    with A1Simulation() as sim:
        with pytest.raises(ValueError, match="vy"):
            sim.controller.set_command(0.1, float("nan"), 0.0)
        np.testing.assert_allclose(sim.controller.set_command(5.0, -5.0, 9.0), [0.6, -0.5, 1.0])


def _run(sim, seconds):
    for _ in range(round(seconds / sim.time_step)):
        sim.step()


def test_walks_forward():
    with A1Simulation() as sim:
        sim.reset()
        _run(sim, 1.5)
        start = sim.robot.read_state()
        sim.controller.set_command(0.3, 0.0, 0.0)
        heights = []
        for _ in range(round(3.5 / sim.time_step)):
            sim.step()
            st = sim.controller.last_state
            heights.append(st.position[2])
            assert abs(st.rpy[0]) < 0.5 and abs(st.rpy[1]) < 0.5
        st = sim.robot.read_state()
        moved = st.position[:2] - start.position[:2]
        assert min(heights) > 0.18
        # 3.5 s at 0.3 m/s, less the acceleration ramp: about 1.0 m forward, little sideways.
        assert 0.85 < moved[0] < 1.15, moved
        assert abs(moved[1]) < 0.12 and abs(st.rpy[2]) < 0.1


def test_stands_still_without_drift():
    with A1Simulation() as sim:
        sim.reset()
        _run(sim, 1.5)
        start = sim.robot.read_state()
        assert 0.22 < start.position[2] < 0.3  # stood up through joint torques
        _run(sim, 4.0)
        st = sim.robot.read_state()
        assert np.linalg.norm(st.position[:2] - start.position[:2]) < 0.02
        assert abs(st.rpy[2] - start.rpy[2]) < 0.02 and abs(st.rpy[0]) < 0.05 and abs(st.rpy[1]) < 0.05


def test_turns_in_place():
    with A1Simulation() as sim:
        sim.reset()
        _run(sim, 1.5)
        yaw0 = sim.robot.read_state().rpy[2]
        sim.controller.set_command(0.0, 0.0, 0.8)
        _run(sim, 2.5)
        st = sim.robot.read_state()
        turned = (st.rpy[2] - yaw0) % (2 * np.pi)
        assert 1.6 < turned < 2.1, turned  # 2.5 s at 0.8 rad/s = 2.0 rad, less the ramp


def test_base_is_never_driven_directly(monkeypatch):
    with A1Simulation() as sim:
        sim.reset()
        calls = []
        for name in (
            "resetBasePositionAndOrientation",
            "resetBaseVelocity",
            "applyExternalForce",
            "applyExternalTorque",
            "createConstraint",
            "resetJointState",
            "changeConstraint",
        ):
            monkeypatch.setattr(p, name, lambda *a, _n=name, **k: calls.append(_n))
        modes = []
        original = p.setJointMotorControlArray

        def spy(body, joints, mode, *args, **kwargs):
            modes.append(mode)
            return original(body, joints, mode, *args, **kwargs)

        monkeypatch.setattr(p, "setJointMotorControlArray", spy)
        _run(sim, 1.5)
        sim.controller.set_command(0.3, 0.1, 0.4)
        _run(sim, 1.0)
        assert calls == []
        assert modes and set(modes) == {p.TORQUE_CONTROL}
        assert sim.robot.read_state().position[2] > 0.2  # it did stand up, by torques alone


@pytest.mark.slow
def test_tracking_acceptance_60s():
    from envs.a1.evaluation import DEFAULT_SEQUENCE, run_sequence, stand_still

    data = run_sequence(DEFAULT_SEQUENCE)
    assert data["falls"] == 0
    assert data["rms_lin"] <= 0.08 and data["rms_yaw"] <= 0.15
    assert data["min_height"] >= 0.18 and data["max_roll"] <= 0.5 and data["max_pitch"] <= 0.5
    still = stand_still(10.0)
    assert still["max_drift_xy"] <= 0.05 and still["max_drift_yaw"] <= 0.05
