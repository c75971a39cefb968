"""The staged 3D solve and the relaxation's dual bound against independent truths: the localized
relaxation alone (the previous path), brute force over sampled certified screws, and the weak
duality inequality itself for arbitrary dual vectors."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sos_safety import ControllerConfig, Polyhedron, SafeTwistController, certify
from sos_safety.scenarios import named_shapes_3d, scenarios_3d
from sos_safety.spatial import GAP_ABS, GAP_REL, KKT_SETTINGS

from .truth import se3_step

CONFIG_3D = ControllerConfig.spatial(Q_p=np.diag([5.0, 2.0, 1.0]))
#: Slack for comparing a bound with a cost evaluated in floating point: J is a sum of a few dozen
#: products of numbers below 10, so its rounding error is below 1e-13; dual_bound accounts for
#: its own rounding. 1e-9 is far above both and far below the 1e-6 optimality tolerance.
FLOAT_SLACK = 1e-9


def tol(cost: float) -> float:
    """The controller's optimality tolerance at ``cost``."""
    return GAP_ABS + GAP_REL * abs(cost)


def cost_of(w, v, reference, config=CONFIG_3D) -> float:
    """``J`` of the twist ``(w, v)`` through scipy's exponential (independent of the controller)."""
    R, M = se3_step(w, config.theta)
    e_p = M @ v - reference.position
    e_R = (R - reference.rotation).reshape(-1, order="F")
    return float(e_p @ config.Q_p @ e_p + e_R @ config.Q_R @ e_R)


def in_certified_set(robot, region, w, v, margin, config=CONFIG_3D) -> bool:
    """Every face holds with ``margin`` after the step (vertices for a polyhedron, the exact
    support ``|E R^T a|`` for an ellipsoid) and ``|v| <= v_limit``."""
    R, M = se3_step(w, config.theta)
    p = M @ v
    if isinstance(robot, Polyhedron):
        h = (region.A @ R @ robot.vertices.T).max(axis=1)
    else:
        h = np.linalg.norm((region.A @ R) * np.asarray(robot.semi_axes), axis=1)
    return bool(np.all(region.A @ p + h <= region.b - margin)) and float(np.linalg.norm(v)) <= config.v_limit


def sampled_feasible_costs(robot, region, reference, margin, rng, n=300, around=None) -> list[float]:
    """Costs of random certified commands: axes on the sphere (and omega = 0), speeds in the
    ball, half of them near ``around`` (the returned command) so that some are nearly optimal."""
    costs = []
    for k in range(n):
        if around is not None and k % 2:
            w = np.asarray(around[0], float) + 0.05 * rng.normal(size=3)
            v = np.asarray(around[1], float) + 0.01 * rng.normal(size=3)
        else:
            w, v = rng.normal(size=3), rng.normal(size=3) * CONFIG_3D.v_limit
        w = w / np.linalg.norm(w) if rng.random() < 0.9 else np.zeros(3)
        if np.linalg.norm(v) > CONFIG_3D.v_limit:
            v *= CONFIG_3D.v_limit / np.linalg.norm(v)
        if in_certified_set(robot, region, w, v, margin):
            costs.append(cost_of(w, v, reference))
    return costs


@pytest.mark.parametrize("name", ["box", "ellipsoid"])
def test_staged_equals_the_localized_relaxation_alone(name):
    """Staged and single-stage (the previous path: every vertex, iterative refinement on) on the same
    scenarios: every command certified, each path's bound below the other's cost (both are
    lower bounds of the same problem), and two "optimal" costs within the larger tolerance
    (``J_a <= bound_a + tol_a <= J* + tol_a <= J_b + tol_a``)."""
    robot = named_shapes_3d()[name]
    staged, single = SafeTwistController(robot, CONFIG_3D), SafeTwistController(robot, CONFIG_3D)
    single.spatial.staged = False
    single.spatial.screen_vertex_certificates = False
    single.spatial.relaxation_settings = dict(KKT_SETTINGS)
    seen_stages, both_optimal = set(), 0
    for case in scenarios_3d(robot, 30, seed=0):
        a, b = staged.solve(case.reference, case.region), single.solve(case.reference, case.region)
        assert a.certified and b.certified
        assert certify(robot, case.region, a.pose).contained
        seen_stages.add(a.extras["relaxation_stages"])
        assert b.extras["relaxation_stages"] == 1
        assert a.extras["relaxation_bound"] <= b.cost + FLOAT_SLACK
        assert b.extras["relaxation_bound"] <= a.cost + FLOAT_SLACK
        if a.status == b.status == "optimal":
            both_optimal += 1
            assert abs(a.cost - b.cost) <= max(tol(a.cost), tol(b.cost)) + FLOAT_SLACK
    assert seen_stages == {1, 2}  # seed 0 has a scenario the unlocalized bound cannot certify
    assert both_optimal >= 28


def test_second_stage_bound_is_the_larger_of_the_two(monkeypatch):
    """The reported bound is the unlocalized relaxation's when that certifies the command, else
    the larger of the unlocalized and localized bounds (recorded as each program returns them)."""
    from sos_safety.spatial_relaxation import SpatialMomentProgram

    returned: list = []
    original = SpatialMomentProgram.solve

    def recording(self, *args, **kwargs):
        sol = original(self, *args, **kwargs)
        returned.append((self.config.localize_branches, sol.bound))
        return sol

    monkeypatch.setattr(SpatialMomentProgram, "solve", recording)
    robot = named_shapes_3d()["box"]
    ctl = SafeTwistController(robot, CONFIG_3D)
    checked = {1: 0, 2: 0}
    for case in scenarios_3d(robot, 30, seed=0):
        returned.clear()
        sol = ctl.solve(case.reference, case.region)
        stages = sol.extras["relaxation_stages"]
        assert [loc for loc, _ in returned] == [False, True][:stages]
        if stages == 1:
            assert sol.status == "optimal" and sol.cost - returned[0][1] <= tol(sol.cost)
        assert all(b <= sol.cost + FLOAT_SLACK for _, b in returned)  # each a lower bound
        assert sol.extras["relaxation_bound"] == max(b for _, b in returned)
        checked[stages] += 1
    assert checked[1] > 0 and checked[2] > 0


@pytest.mark.parametrize("name", ["box", "ellipsoid"])
def test_bound_is_below_sampled_certified_commands(name):
    """Brute force: the bound is below the cost of every sampled certified screw (and the
    returned command is at least as good as the best of them, up to the tolerance)."""
    robot = named_shapes_3d()[name]
    ctl = SafeTwistController(robot, CONFIG_3D)
    rng = np.random.default_rng(5)
    n_samples = 0
    for case in scenarios_3d(robot, 6, seed=17):
        sol = ctl.solve(case.reference, case.region)
        costs = sampled_feasible_costs(
            robot, case.region, case.reference, ctl.spatial.margin, rng, around=(sol.w, sol.v_hat)
        )
        n_samples += len(costs)
        bound = sol.extras["relaxation_bound"]
        assert all(bound <= c + FLOAT_SLACK for c in costs)
        if sol.status == "optimal":
            assert all(sol.cost <= c + tol(sol.cost) + FLOAT_SLACK for c in costs)
    assert n_samples >= 300


@pytest.fixture(scope="module", params=["box", "ellipsoid"])
def solved(request):
    """One relaxation solved, with the truths sampled around its command."""
    robot = named_shapes_3d()[request.param]
    ctl = SafeTwistController(robot, CONFIG_3D)
    case = scenarios_3d(robot, 4, seed=23)[3]
    sol = ctl.solve(case.reference, case.region)
    near = ctl.spatial.screen_faces(case.region)
    prog = ctl.spatial.program(near.n_faces, True)
    params = prog.parameters(near)
    q = prog.cost_vector(case.reference)
    res = prog.program.solve(q, prog.program.b0, params)
    costs = sampled_feasible_costs(
        robot, case.region, case.reference, ctl.spatial.margin, np.random.default_rng(9), around=(sol.w, sol.v_hat)
    )
    assert len(costs) >= 50 and sol.certified
    return prog, q, prog.program.a_data(params), res, min([*costs, sol.cost])


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), scale=st.sampled_from([1e-9, 1e-6, 1e-3, 1e-1, 1.0, 10.0]))
def test_dual_bound_holds_for_any_dual_vector(solved, seed, scale):
    """Weak duality with the residual term: for the solver's dual vector perturbed by noise of
    any size (leaving the cone, breaking A^T z + q = 0) the bound stays below every certified
    command's cost, and it never exceeds the perturbed vector's dual objective -b^T z."""
    prog, q, a_data, res, best_feasible = solved
    rng = np.random.default_rng(seed)
    z = res.z + scale * rng.normal(size=res.z.size) * (1.0 + np.abs(res.z))
    bound = prog.dual_bound(q, a_data, z)
    assert math.isfinite(bound)
    assert bound <= best_feasible + FLOAT_SLACK
    # -b^T z involves only the zero cone's row (y_0 = 1), which the projection leaves alone.
    assert bound <= -(prog.program.b0 @ z)


def test_dual_bound_of_the_solver_dual_is_tight(solved):
    """Not vacuous: the bound from Clarabel's own dual vector is below the best certified cost
    and within the optimality tolerance of the returned command's when it is optimal."""
    prog, q, a_data, res, best_feasible = solved
    bound = prog.dual_bound(q, a_data, res.z)
    assert bound <= best_feasible + FLOAT_SLACK
    assert bound <= res.dual_objective
    assert best_feasible - bound <= tol(best_feasible)


def test_general_shapes_keep_the_solver_bound():
    """Programs with Gram variables have no a-priori bound on them: no rigorous bound (nan from
    dual_bound), and the controller still returns a certified command from the solver's values."""
    from sos_safety import Polynomial, Polytope, Pose3D, SemialgebraicSet3D

    a = (0.3, 0.2, 0.1)
    f = Polynomial({(0, 0, 0): 1.0, (4, 0, 0): -(a[0] ** -4), (0, 4, 0): -(a[1] ** -4), (0, 0, 4): -(a[2] ** -4)})
    robot = SemialgebraicSet3D([f])
    ctl = SafeTwistController(robot, CONFIG_3D)
    prog = ctl.spatial.program(1, False)
    assert not prog._rigorous
    z = np.ones(prog.program.n_rows)
    assert math.isnan(prog.dual_bound(np.zeros(prog.program.n_vars), prog.program.base, z))
    region = Polytope(np.vstack([np.eye(3), -np.eye(3)]), np.array([0.6, 0.4, 0.3, 0.5, 0.4, 0.3]))
    sol = ctl.solve(Pose3D((0.5, 0.1, 0.0)), region)
    assert sol.certified and certify(robot, region, sol.pose).margin >= 0
    assert math.isfinite(sol.extras["relaxation_bound"])
    assert sol.extras["relaxation_bound"] <= sol.cost + tol(sol.cost)


def test_vertex_screening_leaves_the_certified_set_unchanged():
    """Brute force over sampled commands on the variety (unit axes and omega = 0, speeds in and
    on the ball): on every face the dropped vertex certificates hold whenever the kept ones do
    (max over all vertices of a^T (R s + p) is the max over the kept ones, or within the
    face's bound), and faces left with no vertex hold for every command."""
    robot = named_shapes_3d()["box"]
    ctl = SafeTwistController(robot, CONFIG_3D)
    rng = np.random.default_rng(3)
    S, margin = robot.vertices, ctl.spatial.margin
    dropped_vertices = dropped_faces = 0
    for case in scenarios_3d(robot, 25, seed=7):
        near = ctl.spatial.screen_faces(case.region)
        kept_faces, vertices = ctl.spatial.screen_vertices(near)
        kept_rows = [
            int(np.flatnonzero((near.A == a).all(axis=1) & (near.b == b))[0])
            for a, b in zip(kept_faces.A, kept_faces.b, strict=True)
        ]
        assert vertices.shape[0] == len(kept_rows) and vertices.max(initial=0) < S.shape[0]
        kept_sets = {i: set(vertices[row].tolist()) for row, i in enumerate(kept_rows)}
        dropped_faces += near.n_faces - len(kept_rows)
        dropped_vertices += sum(S.shape[0] - len(k) for k in kept_sets.values())
        for _ in range(150):
            w = rng.normal(size=3)
            w = w / np.linalg.norm(w) if rng.random() < 0.85 else np.zeros(3)
            v = rng.normal(size=3)
            v *= CONFIG_3D.v_limit * (1.0 if rng.random() < 0.5 else rng.random() ** (1 / 3)) / np.linalg.norm(v)
            R, M = se3_step(w, CONFIG_3D.theta)
            Z = (S @ R.T + M @ v) @ near.A.T  # (vertices, faces): a_i^T (R s_k + p)
            for i in range(near.n_faces):
                limit = near.b[i] - margin
                if i in kept_sets:
                    kept_max = Z[sorted(kept_sets[i]), i].max()
                    # a dropped vertex is either below a kept one or within the bound; FLOAT_SLACK
                    # covers the rounding of the products (inputs below 10).
                    assert Z[:, i].max() <= max(kept_max, limit) + FLOAT_SLACK
                else:
                    assert Z[:, i].max() <= limit + FLOAT_SLACK
    assert dropped_vertices > 0


def test_vertex_screening_keeps_the_optimum():
    """With and without vertex screening (both staged): every command certified, each bound below
    the other's cost, and two "optimal" costs within the larger tolerance."""
    robot = named_shapes_3d()["box"]
    screened, full = SafeTwistController(robot, CONFIG_3D), SafeTwistController(robot, CONFIG_3D)
    full.spatial.screen_vertex_certificates = False
    fewer = 0
    for case in scenarios_3d(robot, 20, seed=13):
        a, b = screened.solve(case.reference, case.region), full.solve(case.reference, case.region)
        assert a.certified and b.certified and "relaxation_vertices" not in b.extras
        fewer += a.extras["relaxation_vertices"] < robot.vertices.shape[0]
        assert a.extras["relaxation_bound"] <= b.cost + FLOAT_SLACK
        assert b.extras["relaxation_bound"] <= a.cost + FLOAT_SLACK
        if a.status == b.status == "optimal":
            assert abs(a.cost - b.cost) <= max(tol(a.cost), tol(b.cost)) + FLOAT_SLACK
    assert fewer >= 15


@pytest.fixture(scope="module")
def polish_problems():
    """The polish's program for a box and an ellipsoid scenario (one region each)."""
    out = []
    for name in ("box", "ellipsoid"):
        robot = named_shapes_3d()[name]
        ctl = SafeTwistController(robot, CONFIG_3D)
        case = scenarios_3d(robot, 2, seed=29)[1]
        out.append(ctl.spatial.polish_problem(case.reference, case.region, 1e-6))
    return out


@settings(max_examples=40, deadline=None)
@given(
    w=st.tuples(*[st.floats(-1.0, 1.0)] * 3).filter(lambda t: np.linalg.norm(t) > 0.1),
    v=st.tuples(*[st.floats(-0.5, 0.5)] * 3),
    which=st.sampled_from([0, 1]),
)
def test_polish_gradients_match_central_differences(polish_problems, w, v, which):
    """The analytic gradients of the polish's cost and constraints against central differences at
    points with a unit axis (there ``R`` is a rotation, so the ellipsoid's support
    ``|E R^T a| >= min(E) |a|`` is smooth). With step h = 1e-5 the difference errs by at most
    h^2 / 6 |f'''| + eps |f| / h: the functions are polynomials of degree <= 4 in x (and a
    square root bounded away from 0) with |f| <= 10 and |f'''| <= 1e3 on |x| <= 2, so at most
    2e-8; 1e-6 leaves a factor 50."""
    prob = polish_problems[which]
    w = np.asarray(w) / np.linalg.norm(w)
    x = np.concatenate([w, np.asarray(v)])
    h = 1e-5
    for f, df in (("fun", "jac"), ("ineq", "ineq_jac"), ("eq", "eq_jac")):
        J = np.atleast_2d(prob[df](x))
        fd = np.stack(
            [(np.atleast_1d(prob[f](x + h * e)) - np.atleast_1d(prob[f](x - h * e))) / (2 * h) for e in np.eye(6)],
            axis=-1,
        )
        assert J.shape == fd.shape
        np.testing.assert_allclose(J, fd, rtol=0, atol=1e-6)


@pytest.mark.parametrize("name", ["box", "ellipsoid"])
def test_analytic_polish_keeps_the_optimum(name):
    """Analytic against differenced polish gradients (the previous polish): both certified, and
    two "optimal" costs within the larger tolerance (both are within it of J*)."""
    robot = named_shapes_3d()[name]
    new, old = SafeTwistController(robot, CONFIG_3D), SafeTwistController(robot, CONFIG_3D)
    old.spatial.analytic_polish = False
    both = 0
    for case in scenarios_3d(robot, 15, seed=31):
        a, b = new.solve(case.reference, case.region), old.solve(case.reference, case.region)
        assert a.certified and b.certified and certify(robot, case.region, a.pose).contained
        if a.status == b.status == "optimal":
            both += 1
            assert abs(a.cost - b.cost) <= max(tol(a.cost), tol(b.cost)) + FLOAT_SLACK
    assert both >= 12
