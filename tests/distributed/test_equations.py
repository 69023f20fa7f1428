"""The equations of Algorithm 1 themselves: eq. (4), eqs. (6)-(7), constraints (9)-(10).

Two agents with linear dynamics, where the answers are in closed form:
ż_1 = A z_1 + B u_1 + C z_2 (agent 0 reads agent 1), ż_2 = A z_2 + B u_2.
"""

import numpy as np
import pytest
import scipy.linalg

from ntgpy import BSplineBasis, FlatSystem
from ntgpy.distributed import (CONSISTENCY, DEVIATION, Agent, CoupledAgents, DistributedOptions,
                               DistributedRHC, agent_step, assumed_trajectory,
                               feasible_trajectory, quadratic_form,
                               terminal_set_from_linearization)
from ntgpy.distributed.update import _build  # the worker's build, to inspect Problem 1
from ntgpy.trajectory import SampledTrajectory

A = np.array([[0.0, 1.0], [-1.0, -0.2]])
B = np.array([[0.0], [1.0]])
C = np.array([[0.0, 0.0], [0.3, 0.1]])
T, DELTA = 2.0, 0.2


def _agent(reads_other):
    """A double-integrator-like agent: output y = z_1, u = ÿ + y + 0.2 ẏ − (C z_other)_2."""
    npar = 2 if reads_other else 0

    def inputs(y, p):
        u = y[0][2] + y[0][0] + 0.2 * y[0][1]
        return [u - (0.3 * p[0] + 0.1 * p[1]) if reads_other else u]

    def dyn(z, zo, u):
        f = [z[1], -z[0] - 0.2 * z[1] + u[0]]
        if reads_other:
            f[1] += 0.3 * zo[0] + 0.1 * zo[1]
        return f

    sys_ = FlatSystem(states=lambda y, p: [y[0][0], y[0][1]], inputs=inputs, nderivs=2,
                      nparams=npar)
    ts = terminal_set_from_linearization(A, B, np.eye(2), [[0.1]], radius=0.05)
    return Agent(system=sys_, dynamics=dyn, terminal=ts,
                 basis=BSplineBasis.uniform(0, T, 4, 5, 2), timepts=np.linspace(0, T, 41),
                 integral_cost=lambda x, u, p: x[0]**2 + x[1]**2 + 0.1 * u[0]**2,
                 terminal_cost=lambda x, u, p: quadratic_form(x, ts.P),
                 input_bounds=(-5, 5), output_map=lambda z: np.atleast_2d(z[0]))


@pytest.fixture(scope="module")
def pair():
    return CoupledAgents(agents=(_agent(True), _agent(False)), upstream=((0, 1), (1,)))


def _exact_linear_plan(M, z0, t0, tau, u=None):
    Z = np.array([scipy.linalg.expm(M * s) @ z0 for s in tau]).T
    return SampledTrajectory(t0, tau, Z, M @ Z, u)


def test_assumed_trajectory_is_remainder_then_linear_response():
    # eq. (4): on [t_{k+1}, t_k + T] the remainder of z^p(·; t_k), then ż = A_d z from
    # z^p(t_k + T; t_k). A plan that is itself an exact solution of ż = M z (sampled with its
    # derivative: cubic Hermite, error O(h^4) = 1e-10 at h = 0.01).
    M = np.array([[0.0, 1.0], [-2.0, -0.5]])
    Ad = np.array([[-1.0, 0.5], [0.0, -2.0]])
    tau = np.linspace(0.0, T, 201)
    z0 = np.array([1.0, -0.5])
    plan = _exact_linear_plan(M, z0, 0.7, tau)
    zh = assumed_trajectory(plan, Ad, 0.7 + DELTA)
    t = zh.time
    head = t <= plan.t_end + 1e-12
    exact_head = np.array([scipy.linalg.expm(M * (s - 0.7)) @ z0 for s in t[head]]).T
    np.testing.assert_allclose(zh.x[:, head], exact_head, atol=1e-9)
    zT = scipy.linalg.expm(M * T) @ z0
    exact_tail = np.array([scipy.linalg.expm(Ad * (s - plan.t_end)) @ zT for s in t[~head]]).T
    np.testing.assert_allclose(zh.x[:, ~head], exact_tail, atol=1e-9)
    np.testing.assert_allclose(zh.xdot[:, ~head], Ad @ zh.x[:, ~head], atol=1e-12)
    assert zh.t_start == pytest.approx(0.9) and zh.u is None


def test_feasible_trajectory_closed_form(pair):
    # eqs. (6)-(7): z̄_1 integrates ż = A z + B ū + C ẑ_2 from the measured z_1, with ū the
    # previous plan's control (here constant u_c) until t_{k-1} + T, then ū = −K z̄.
    # ẑ_2 is constant (w), so both pieces are linear ODEs with constant forcing: exact by an
    # augmented matrix exponential. RK4 at h = 0.01 is O(h^4): 1e-8 is the tolerance.
    ag = pair.agents[0]
    _, _, rk4 = _build(ag)
    tau = np.union1d(np.linspace(0.0, T, 201), [T - DELTA])
    t_prev, t_now = 1.0, 1.0 + DELTA
    u_c, w = 0.4, np.array([0.2, -0.1])
    prev = SampledTrajectory(t_prev, tau, np.zeros((2, tau.size)), None,
                             np.full((1, tau.size), u_c))
    other = SampledTrajectory(t_now, tau, np.tile(w[:, None], tau.size), np.zeros((2, tau.size)))
    z_now = np.array([0.3, 0.1])
    for integrator in (rk4, None):      # compiled and Python loops
        fe = feasible_trajectory(ag, integrator, (1,), z_now, t_now, prev, {1: other})
        K = ag.terminal.K
        s_sw = prev.t_end - t_now
        # piece 1: ż = A z + (B u_c + C w)
        M1 = np.block([[A, (B[:, 0] * u_c + C @ w)[:, None]], [np.zeros((1, 3))]])
        head = fe.tau <= s_sw + 1e-9
        Z1 = np.array([(scipy.linalg.expm(M1 * s) @ np.r_[z_now, 1.0])[:2] for s in fe.tau[head]]).T
        np.testing.assert_allclose(fe.x[:, head], Z1, atol=1e-8)
        np.testing.assert_allclose(fe.u[:, head], u_c, atol=1e-12)
        # piece 2: ż = (A − B K) z + C w from z(s_sw)
        z_sw = (scipy.linalg.expm(M1 * s_sw) @ np.r_[z_now, 1.0])[:2]
        M2 = np.block([[A - B @ K, (C @ w)[:, None]], [np.zeros((1, 3))]])
        tail = ~head
        Z2 = np.array([(scipy.linalg.expm(M2 * (s - s_sw)) @ np.r_[z_sw, 1.0])[:2]
                       for s in fe.tau[tail]]).T
        np.testing.assert_allclose(fe.x[:, tail], Z2, atol=1e-8)
        np.testing.assert_allclose(fe.u[:, tail], -K @ fe.x[:, tail], atol=1e-12)


def _first_task(pair, a, b):
    ctrl = DistributedRHC(pair, DELTA, options=DistributedOptions(deviation_bound=a,
                                                                  consistency_bound=b))
    z0 = np.array([0.5, 0.0, -0.4, 0.2])
    ctrl.start(0.0, z0)
    # the state at t_1 differs from the initial plan's (a disturbance), so (9)-(10) matter
    return ctrl, ctrl.tasks(DELTA, ctrl.plans[0].states(DELTA)[:, 0].tolist() + [-0.2, 0.3])


def _constraint_gaps(pair, task):
    plan, rec, _ = agent_step(task)
    ag, prob, rk4 = _build(pair.agents[task.index])
    fe = feasible_trajectory(ag, rk4, task.neighbours, task.z_now, task.t_now, task.prev_plan,
                             task.assumed)
    tp = task.t_now + prob.timepts
    P = ag.terminal.P
    q = lambda Z: np.einsum("in,ij,jn->n", Z, P, Z)  # noqa: E731
    zp, zb = plan.states(tp), fe.states(tp)
    zh = task.assumed[task.index].states(tp)
    return rec, q(zp) - q(zb), q(zp - zh) - q(zb - zh)


@pytest.mark.parametrize("which", [DEVIATION, CONSISTENCY])
def test_constraints_9_and_10_bind_when_tight(pair, which):
    # Constraint (9): ‖z^p‖²_P − ‖z̄‖²_P ≤ a; (10): ‖z^p − ẑ‖²_P − ‖z̄ − ẑ‖²_P ≤ b, at every
    # timept. With a loose bound (10) the solution leaves it inactive (its largest gaps are
    # 8.6e-4 for (9) and 5.1e-5 for (10)); with a tighter one, below those, the constraint is
    # active at some timept (to IPOPT's tolerance, 2e-6 here) and the cost rises. (Much
    # smaller bounds make this small problem infeasible: its feasible pair misses the
    # terminal set, 0.0551 > 0.05, so Theorem 1's premise fails.)
    loose = 10.0
    tight = {DEVIATION: 1e-4, CONSISTENCY: 3e-5}[which]
    a_b = {DEVIATION: (tight, loose), CONSISTENCY: (loose, tight)}[which]
    col = {DEVIATION: 1, CONSISTENCY: 2}[which]
    _, tasks_l = _first_task(pair, loose, loose)
    _, tasks_t = _first_task(pair, *a_b)
    out_l = _constraint_gaps(pair, tasks_l[0])
    out_t = _constraint_gaps(pair, tasks_t[0])
    assert out_l[0].success and out_t[0].success
    assert np.max(out_l[col]) < loose - 1.0                      # inactive
    assert np.max(out_t[col]) == pytest.approx(tight, abs=2e-6)  # active: g = bound
    assert np.max(out_t[col]) <= tight + 2e-6                     # and never exceeded
    assert out_t[0].cost > out_l[0].cost + 1e-6
