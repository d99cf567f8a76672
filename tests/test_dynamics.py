"""Dynamic model: rigid-body terms against pinocchio, properties, regressor, eq. 8.

The rigid part (``rigid_terms_q``) is compared with an independent rigid-body
library (pinocchio) on the same mechanism; the velocity-reference model and
the regressor are checked against that rigid part mapped to ``mu`` here, in
the test, without the model's internal basis.
"""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
import pytest

from companion.model import (
    BASE_PARAMETERS,
    ModelParams,
    VelocityRefModel,
    base_parameters,
    regressor,
    rigid_mass_matrix_mu,
    rigid_terms_q,
)
from companion.model.dynamics import N_BASE, loop_gains, zero_pose_inertia

DEFAULT = ModelParams()


# ----------------------------------------------------------------- helpers


def _random_q(rng: np.random.Generator) -> np.ndarray:
    return np.concatenate([rng.uniform(-10.0, 10.0, 3), rng.uniform(-math.pi, math.pi, 4)])


def _random_params(rng: np.random.Generator) -> ModelParams:
    """Non-default physical parameters; inertias obey the triangle inequality.

    The servo armatures span ~0.1x to ~3x the default (0.010, 0.010, 0.005).
    """

    def rod_like(m: float, length: float) -> tuple[float, float, float]:
        axial = m * rng.uniform(1e-4, 5e-3)
        transverse = m * length**2 / 12 * rng.uniform(0.5, 2.0)
        return (axial, transverse * rng.uniform(0.8, 1.0), transverse)

    l1, l2, l3 = rng.uniform(0.1, 0.8), rng.uniform(0.1, 0.6), rng.uniform(0.05, 0.4)
    m1, m2, m3 = rng.uniform(0.02, 1.0, 3)
    return ModelParams(
        l1=l1,
        l2=l2,
        l3=l3,
        r=rng.uniform(0.0, 0.3),
        m0=rng.uniform(0.5, 8.0),
        I0=rng.uniform(0.005, 0.3),
        m1=m1,
        m2=m2,
        m3=m3,
        c1=rng.uniform(0.0, l1),
        c2=rng.uniform(0.0, l2),
        c3=rng.uniform(0.0, l3),
        I1z=m1 * rng.uniform(1e-4, 5e-3),
        I2=rod_like(m2, l2),
        I3=rod_like(m3, l3),
        armature=tuple(rng.uniform(0.001, 0.03, 3)),
        kv=tuple(rng.uniform(0.1, 20.0, 7)),
        g=rng.uniform(9.78, 9.83),
    )


def _T(q: np.ndarray) -> np.ndarray:
    """q_dot = T mu, written out here (not the model's)."""
    c, s = math.cos(q[3]), math.sin(q[3])
    T = np.eye(7)
    T[:2, :2] = [[c, -s], [s, c]]
    return T


def _T_dot(q: np.ndarray, mu: np.ndarray) -> np.ndarray:
    c, s, w = math.cos(q[3]), math.sin(q[3]), mu[3]
    Td = np.zeros((7, 7))
    Td[:2, :2] = [[-s * w, -c * w], [c * w, -s * w]]
    return Td


def _mu_terms(p: ModelParams, q: np.ndarray, mu: np.ndarray):
    """Mmu, Cmu, Gmu - f_hover from rigid_terms_q (DESIGN.md, step 1-2)."""
    T = _T(q)
    Mq, Cq, Gq = rigid_terms_q(p, q, T @ mu)
    Mmu = T.T @ Mq @ T
    Cmu = T.T @ (Mq @ _T_dot(q, mu) + Cq @ T)
    f_hover = np.array([0.0, 0.0, p.m_total * p.g, 0.0, 0.0, 0.0, 0.0])
    return Mmu, Cmu, T.T @ Gq - f_hover


def _pinocchio_model(p: ModelParams) -> pin.Model:
    """The same mechanism built joint by joint in pinocchio (nq = nv = 7).

    Base: PX, PY, PZ, RZ (the vehicle body, m0 and yaw inertia I0, on RZ).
    Joint 1: RZ placed r below the vehicle centre; link 1 with its CoM c1
    below joint 1. Joint 2: revolute about -y placed l1 below joint 1 (so a
    positive q2 turns the link's x axis up); link 2 CoM at [c2, 0, 0],
    inertia diag(I2). Joint 3: same axis, at [l2, 0, 0]; link 3 likewise.
    Inertias that the model leaves out (vehicle roll/pitch, link-1
    transverse) are given arbitrary values: they must not matter.

    Servo armature: ``model.armature`` (size nv), zero on the vehicle
    coordinates and (Ia1, Ia2, Ia3) on q1, q2, q3. In the installed
    pinocchio (4.1) crba adds it to the diagonal of M and rnea adds
    ``armature * q_ddot`` (checked on a 2-joint chain against the same model
    without armature; computeGeneralizedGravity is unaffected), so the
    comparison below needs no explicit armature term.
    """
    model = pin.Model()
    model.gravity.linear = np.array([0.0, 0.0, -p.g])
    eye = pin.SE3.Identity()

    def at(x: float, y: float, z: float) -> pin.SE3:
        return pin.SE3(np.eye(3), np.array([x, y, z]))

    j = model.addJoint(0, pin.JointModelPX(), eye, "x")
    j = model.addJoint(j, pin.JointModelPY(), eye, "y")
    j = model.addJoint(j, pin.JointModelPZ(), eye, "z")
    j = model.addJoint(j, pin.JointModelRZ(), eye, "psi")
    model.appendBodyToJoint(j, pin.Inertia(p.m0, np.zeros(3), np.diag([0.031, 0.027, p.I0])), eye)
    j = model.addJoint(j, pin.JointModelRZ(), at(0.0, 0.0, -p.r), "q1")
    model.appendBodyToJoint(j, pin.Inertia(p.m1, np.array([0.0, 0.0, -p.c1]), np.diag([0.013, 0.011, p.I1z])), eye)
    axis = np.array([0.0, -1.0, 0.0])
    j = model.addJoint(j, pin.JointModelRevoluteUnaligned(axis), at(0.0, 0.0, -p.l1), "q2")
    model.appendBodyToJoint(j, pin.Inertia(p.m2, np.array([p.c2, 0.0, 0.0]), np.diag(p.I2)), eye)
    j = model.addJoint(j, pin.JointModelRevoluteUnaligned(axis), at(p.l2, 0.0, 0.0), "q3")
    model.appendBodyToJoint(j, pin.Inertia(p.m3, np.array([p.c3, 0.0, 0.0]), np.diag(p.I3)), eye)
    assert model.nq == 7 and model.nv == 7
    model.armature = np.array([0.0, 0.0, 0.0, 0.0, *p.armature])
    return model


# ------------------------------------------------- against pinocchio


def test_pinocchio_tip_frame_matches_forward_kinematics():
    # Sanity of the pinocchio mechanism itself: the point [l3, 0, 0] of the
    # joint-3 frame is the end effector xi(q).
    from companion.model import forward_kinematics

    rng = np.random.default_rng(1)
    for _ in range(50):
        p = _random_params(rng)
        model = _pinocchio_model(p)
        data = model.createData()
        q = _random_q(rng)
        pin.forwardKinematics(model, data, q)
        tip = data.oMi[model.njoints - 1].act(np.array([p.l3, 0.0, 0.0]))
        np.testing.assert_allclose(tip, forward_kinematics(p, q), atol=1e-12)


def test_rigid_terms_match_pinocchio():
    # Mq (crba, upper triangle symmetrised), Gq (generalised gravity) and the
    # Coriolis product Cq(q, q_dot) q_dot = rnea(q, q_dot, 0) - G at 200 random
    # states with random physical parameters. A Coriolis matrix is not unique,
    # so only its product with q_dot is compared. The random armatures are
    # on pinocchio's side as model.armature (see _pinocchio_model); leaving
    # them out there shows as a deviation of up to 3e-2 in Mq. Largest
    # deviations seen with this seed: Mq 1.8e-15, Gq 1.4e-14 (on |Gq| up to
    # ~1e2 N), Cq q_dot 1.6e-14, i.e. round-off.
    rng = np.random.default_rng(2021)
    worst = {"M": 0.0, "G": 0.0, "Cqd": 0.0}
    for _ in range(200):
        p = _random_params(rng)
        model = _pinocchio_model(p)
        data = model.createData()
        q = _random_q(rng)
        qd = rng.uniform(-2.0, 2.0, 7)
        M_pin = pin.crba(model, data, q).copy()
        M_pin = np.triu(M_pin) + np.triu(M_pin, 1).T
        G_pin = pin.computeGeneralizedGravity(model, data, q).copy()
        c_pin = pin.rnea(model, data, q, qd, np.zeros(7)) - G_pin
        Mq, Cq, Gq = rigid_terms_q(p, q, qd)
        worst["M"] = max(worst["M"], float(np.max(np.abs(Mq - M_pin))))
        worst["G"] = max(worst["G"], float(np.max(np.abs(Gq - G_pin))))
        worst["Cqd"] = max(worst["Cqd"], float(np.max(np.abs(Cq @ qd - c_pin))))
    assert max(worst.values()) < 1e-9, worst


def test_pinocchio_applies_the_armature():
    # The two tests above rely on pinocchio's crba and rnea including
    # model.armature; check that on the mechanism itself (a pinocchio that
    # ignored it would make them fail, not pass, but say so plainly here).
    rng = np.random.default_rng(4)
    for _ in range(20):
        p = _random_params(rng)
        with_arm, without = _pinocchio_model(p), _pinocchio_model(p)
        without.armature = np.zeros(7)
        dw, dn = with_arm.createData(), without.createData()
        q, qd, qdd = _random_q(rng), rng.uniform(-2, 2, 7), rng.uniform(-5, 5, 7)
        arm = np.array([0.0, 0.0, 0.0, 0.0, *p.armature])
        dM = np.triu(pin.crba(with_arm, dw, q)) - np.triu(pin.crba(without, dn, q))
        np.testing.assert_allclose(dM, np.diag(arm), atol=1e-12)
        dtau = pin.rnea(with_arm, dw, q, qd, qdd) - pin.rnea(without, dn, q, qd, qdd)
        np.testing.assert_allclose(dtau, arm * qdd, atol=1e-12)
        dG = pin.computeGeneralizedGravity(with_arm, dw, q) - pin.computeGeneralizedGravity(without, dn, q)
        np.testing.assert_allclose(dG, 0.0, atol=1e-12)


def test_full_inverse_dynamics_matches_pinocchio():
    # Mq q_ddot + Cq q_dot + Gq = rnea(q, q_dot, q_ddot): all terms together,
    # armature included (rnea adds armature * q_ddot). Largest deviation seen
    # with this seed: 2.8e-14 on |tau| up to 1.3e2.
    rng = np.random.default_rng(99)
    for _ in range(100):
        p = _random_params(rng)
        model = _pinocchio_model(p)
        data = model.createData()
        q, qd, qdd = _random_q(rng), rng.uniform(-2, 2, 7), rng.uniform(-5, 5, 7)
        Mq, Cq, Gq = rigid_terms_q(p, q, qd)
        np.testing.assert_allclose(Mq @ qdd + Cq @ qd + Gq, pin.rnea(model, data, q, qd, qdd), atol=1e-9)


# ------------------------------------------------------ properties


@pytest.mark.parametrize("seed", [0, 1])
def test_mass_matrix_symmetric_positive_definite(seed):
    rng = np.random.default_rng(seed)
    for k in range(300):
        p = DEFAULT if k % 2 == 0 else _random_params(rng)
        q = _random_q(rng)
        Mq, _, _ = rigid_terms_q(p, q, np.zeros(7))
        np.testing.assert_array_equal(Mq, Mq.T)
        np.linalg.cholesky(Mq)  # raises if not positive definite
        assert np.min(np.linalg.eigvalsh(Mq)) > 0.0


def test_arm_straight_down_keeps_mass_matrix_positive_definite():
    # Worst case for the heading inertia: a = b = -pi/2, only I1z + I2xx + I3xx
    # (2e-5 kg m^2 each by default) resist phi. The joint-1 armature adds
    # Ia1 = 0.010 on q1, so Mq[q1, q1] = 0.01006 instead of 6e-5.
    q = np.array([0.0, 0.0, 0.0, 0.3, 0.2, -math.pi / 2, 0.0])
    Mq, _, _ = rigid_terms_q(DEFAULT, q, np.zeros(7))
    np.linalg.cholesky(Mq)
    np.testing.assert_allclose(Mq[4, 4], 6.0e-5 + 0.010, rtol=1e-12)
    Mq0, _, _ = rigid_terms_q(DEFAULT.with_(armature=(0.0, 0.0, 0.0)), q, np.zeros(7))
    np.testing.assert_allclose(Mq0[4, 4], 6.0e-5, rtol=1e-12)


def test_armature_bounds_the_joint_loop_bandwidth():
    # The armature is a constant diagonal term on q1..q3 (no Coriolis, no
    # gravity): Mq - Mq(armature = 0) = diag(0, 0, 0, 0, Ia1, Ia2, Ia3) at any
    # state, so Mq[jj] >= Ia_j and the joint loop bandwidth Kv_j / Mq[jj]
    # stays <= Kv_j / Ia_j (300, 300, 200 1/s with the defaults) in every pose.
    rng = np.random.default_rng(11)
    for k in range(200):
        p = DEFAULT if k % 2 == 0 else _random_params(rng)
        p0 = p.with_(armature=(0.0, 0.0, 0.0))
        q, qd = _random_q(rng), rng.uniform(-2.0, 2.0, 7)
        Mq, Cq, Gq = rigid_terms_q(p, q, qd)
        Mq0, Cq0, Gq0 = rigid_terms_q(p0, q, qd)
        np.testing.assert_allclose(Mq - Mq0, np.diag([0.0, 0.0, 0.0, 0.0, *p.armature]), rtol=0, atol=1e-15)
        np.testing.assert_array_equal(Cq, Cq0)
        np.testing.assert_array_equal(Gq, Gq0)
        assert np.all(loop_gains(p)[4:] / np.diag(Mq)[4:] <= loop_gains(p)[4:] / np.array(p.armature))


def test_mass_matrix_derivative_minus_two_c_is_skew():
    # Mq_dot along q(t) with velocity q_dot, by central differences. Mq depends
    # on q only through smooth trig terms with coefficients <= ~1 kg m^2
    # (random parameters); with h = 1e-6 the truncation error is
    # h^2 |Mq'''| |q_dot|^3 / 6 ~ 1e-12 * 8 and the round-off is
    # eps |Mq| / h ~ 2e-16 * 10 / 1e-6 = 2e-9 (a bound; the measured worst
    # |N + N^T| is 4e-10 with this seed). So 1e-7 leaves a >50x margin, while
    # a wrong Coriolis entry shows at O(|Mq_dot|), up to ~2 here.
    rng = np.random.default_rng(42)
    h = 1e-6
    worst_skew = worst_sum = 0.0
    for k in range(300):
        p = DEFAULT if k % 3 == 0 else _random_params(rng)
        q = _random_q(rng)
        qd = rng.uniform(-2.0, 2.0, 7)
        Mp, _, _ = rigid_terms_q(p, q + h * qd, qd)
        Mm, _, _ = rigid_terms_q(p, q - h * qd, qd)
        Md = (Mp - Mm) / (2 * h)
        _, Cq, _ = rigid_terms_q(p, q, qd)
        N = Md - 2 * Cq
        worst_skew = max(worst_skew, float(np.max(np.abs(N + N.T))))
        # the Christoffel C has the stronger property Mq_dot = Cq + Cq^T
        worst_sum = max(worst_sum, float(np.max(np.abs(Md - Cq - Cq.T))))
        # and x^T N x = 0 for any x
        x = rng.normal(size=7)
        assert abs(x @ N @ x) < 1e-7
    assert worst_skew < 1e-7, worst_skew
    assert worst_sum < 1e-7, worst_sum


def test_coriolis_is_linear_in_q_dot():
    rng = np.random.default_rng(8)
    p = _random_params(rng)
    q = _random_q(rng)
    a, b = rng.normal(size=7), rng.normal(size=7)
    _, Ca, _ = rigid_terms_q(p, q, a)
    _, Cb, _ = rigid_terms_q(p, q, b)
    _, Cab, _ = rigid_terms_q(p, q, 2.0 * a - 3.0 * b)
    np.testing.assert_allclose(Cab, 2.0 * Ca - 3.0 * Cb, atol=1e-13)


# ------------------------------------------------------- hand checks


def test_gravity_by_hand():
    # Arm horizontal (q2 = q3 = 0): the pitch torque needed to hold links 2+3
    # is g times their first moment about joint 2, m2 c2 + m3 (l2 + c3); about
    # joint 3 only link 3 counts, g m3 c3. Default numbers:
    # 9.81 (0.12 * 0.117 + 0.14 * (0.26 + 0.042)) = 9.81 * 0.05632 = 0.55250 N m,
    # 9.81 * 0.14 * 0.042 = 0.057683 N m. Vertical: total weight 2.91 kg * g.
    p = DEFAULT
    for psi, q1 in [(0.0, 0.0), (1.2, -2.0), (-3.0, 0.5)]:
        q = np.array([3.0, -1.0, 7.0, psi, q1, 0.0, 0.0])
        _, _, Gq = rigid_terms_q(p, q, np.zeros(7))
        np.testing.assert_allclose(Gq[5], p.g * (p.m2 * p.c2 + p.m3 * (p.l2 + p.c3)), rtol=1e-14)
        np.testing.assert_allclose(Gq[5], 0.552499, atol=1e-6)
        np.testing.assert_allclose(Gq[6], p.g * p.m3 * p.c3, rtol=1e-14)
        np.testing.assert_allclose(Gq[6], 0.057683, atol=1e-6)
        np.testing.assert_allclose(Gq[2], p.m_total * p.g, rtol=1e-14)
        np.testing.assert_allclose(Gq[[0, 1, 3, 4]], 0.0, atol=0.0)
        # arm straight down: no gravity torque on the pitch joints
        q[5], q[6] = -math.pi / 2, 0.0
        _, _, Gq = rigid_terms_q(p, q, np.zeros(7))
        np.testing.assert_allclose(Gq[5:], 0.0, atol=1e-15)
        # forearm folded straight up with upper arm horizontal: joint 3 sees none
        q[5], q[6] = 0.0, math.pi / 2
        _, _, Gq = rigid_terms_q(p, q, np.zeros(7))
        np.testing.assert_allclose(Gq[6], 0.0, atol=1e-15)
        np.testing.assert_allclose(Gq[5], p.g * (p.m2 * p.c2 + p.m3 * p.l2), rtol=1e-14)


def test_base_parameters_by_hand():
    p = DEFAULT
    theta = dict(zip(BASE_PARAMETERS, base_parameters(p), strict=True))
    assert len(BASE_PARAMETERS) == N_BASE == 12
    assert BASE_PARAMETERS[10:] == ("Ia1", "Ia3")
    assert theta["m_total"] == pytest.approx(2.5 + 0.15 + 0.12 + 0.14)
    assert theta["A"] == pytest.approx(0.12 * 0.117 + 0.14 * 0.26)
    assert theta["B"] == pytest.approx(0.14 * 0.042)
    assert theta["E"] == pytest.approx(0.14 * 0.26 * 0.042)
    # D2 carries the joint-2 armature Ia2 = 0.010 (link 1 does not pitch, so
    # Ia2 multiplies exactly the same term Mq[q2, q2]; only the sum is a base
    # parameter); I2yy = m2 l2^2 / 12 by default.
    assert theta["D2"] == pytest.approx(0.12 * 0.117**2 + 0.14 * 0.26**2 + 0.12 * 0.26**2 / 12 + 0.010)
    assert (theta["Ia1"], theta["Ia3"]) == (0.010, 0.005)
    p = p.with_(armature=(0.02, 0.03, 0.04))
    theta_p, theta_0 = base_parameters(p), base_parameters(DEFAULT)
    np.testing.assert_array_equal(theta_p[10:], [0.02, 0.04])
    i_d2 = BASE_PARAMETERS.index("D2")
    assert theta_p[i_d2] - theta_0[i_d2] == pytest.approx(0.03 - 0.010, rel=1e-12)
    others = [j for j in range(10) if j != i_d2]
    np.testing.assert_array_equal(theta_p[others], theta_0[others])


# ---------------------------------------------------- mu coordinates


def test_regressor_reproduces_the_rigid_model_in_mu():
    # Y(q, mu, v) theta = Mmu v + Cmu mu + Gmu - f_hover with Mmu, Cmu, Gmu
    # built here from rigid_terms_q (DESIGN.md step 1) for random parameters.
    rng = np.random.default_rng(123)
    for _ in range(200):
        p = _random_params(rng)
        q, mu, v = _random_q(rng), rng.uniform(-2, 2, 7), rng.uniform(-3, 3, 7)
        Mmu, Cmu, Gmu_h = _mu_terms(p, q, mu)
        Y = regressor(q, mu, v, p.g)
        assert Y.shape == (7, 12)
        np.testing.assert_allclose(Y @ base_parameters(p), Mmu @ v + Cmu @ mu + Gmu_h, atol=1e-10)
        np.testing.assert_allclose(rigid_mass_matrix_mu(p, q), Mmu, atol=1e-12)


def test_velocity_ref_model_from_params():
    # eq. 8: mu_ref = Kv^-1 (Mmu mu_dot + Cmu mu + Gmu - f_hover) + mu.
    rng = np.random.default_rng(321)
    for _ in range(200):
        p = _random_params(rng) if rng.random() < 0.8 else DEFAULT
        model = VelocityRefModel.from_params(p)
        q, mu, mu_dot = _random_q(rng), rng.uniform(-2, 2, 7), rng.uniform(-3, 3, 7)
        Y = regressor(q, mu, mu_dot, p.g)
        expected = (Y @ base_parameters(p)) / loop_gains(p) + mu
        np.testing.assert_allclose(model.mu_ref(q, mu, mu_dot), expected, atol=1e-10)
        Mmu, Cmu, Gmu_h = _mu_terms(p, q, mu)
        t = model.terms(q, mu)
        np.testing.assert_allclose(t.M, Mmu / loop_gains(p)[:, None], atol=1e-12)
        np.testing.assert_allclose(t.c, (Cmu @ mu) / loop_gains(p) + mu, atol=1e-10)
        np.testing.assert_allclose(t.G, Gmu_h / loop_gains(p), atol=1e-10)
        # Mmu is symmetric, M = Kv^-1 Mmu is not when the Kv entries differ
        np.testing.assert_allclose(loop_gains(p)[:, None] * t.M, (loop_gains(p)[:, None] * t.M).T, atol=1e-12)


def test_velocity_ref_m_is_not_symmetric_with_distinct_gains():
    t = VelocityRefModel.from_params(DEFAULT).terms(np.zeros(7), np.zeros(7))
    assert not np.allclose(t.M, t.M.T)


def test_from_table_equals_from_params():
    rng = np.random.default_rng(5)
    for _ in range(20):
        p = _random_params(rng)
        table = base_parameters(p)[None, :] / loop_gains(p)[:, None]  # pi[i, j] = theta_j / Kv_i
        a = VelocityRefModel.from_params(p)
        b = VelocityRefModel.from_table(table, p.g)
        np.testing.assert_array_equal(a.pi, b.pi)
        q, mu, v = _random_q(rng), rng.normal(size=7), rng.normal(size=7)
        np.testing.assert_allclose(a.mu_ref(q, mu, v), b.mu_ref(q, mu, v), rtol=0, atol=1e-14)


def test_from_table_rejects_bad_tables():
    with pytest.raises(ValueError, match="shape"):
        VelocityRefModel.from_table(np.zeros((7, 9)))
    with pytest.raises(ValueError, match="shape"):
        VelocityRefModel.from_table(np.zeros((7, 10)))  # a table from before the armature
    with pytest.raises(ValueError, match="shape"):
        VelocityRefModel.from_table(np.zeros((7, 13)))  # a table with a separate Ia2 column
    with pytest.raises(ValueError, match="shape"):
        VelocityRefModel.from_table(np.zeros((12, 7)))
    bad = np.zeros((7, 12))
    bad[2, 3] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        VelocityRefModel.from_table(bad)


def test_forward_dynamics_inverts_mu_ref():
    rng = np.random.default_rng(77)
    for _ in range(200):
        p = _random_params(rng)
        model = VelocityRefModel.from_params(p)
        q, mu, v = _random_q(rng), rng.uniform(-2, 2, 7), rng.uniform(-3, 3, 7)
        np.testing.assert_allclose(model.mu_dot(q, mu, model.mu_ref(q, mu, v)), v, atol=1e-8)


def test_terms_at_rest():
    # mu = 0: no Coriolis term and the identity of C multiplies zero, so c = 0;
    # the hover feedforward cancels the weight on u_n and nothing else acts on
    # the vehicle, so G is zero on the four vehicle channels. The joints keep
    # the gravity droop Gq / Kv.
    rng = np.random.default_rng(6)
    for k in range(100):
        p = DEFAULT if k == 0 else _random_params(rng)
        q = _random_q(rng)
        t = VelocityRefModel.from_params(p).terms(q, np.zeros(7))
        np.testing.assert_allclose(t.c, 0.0, atol=1e-15)
        np.testing.assert_allclose(t.G[:4], 0.0, atol=1e-15)
        _, _, Gq = rigid_terms_q(p, q, np.zeros(7))
        np.testing.assert_allclose(t.G[4:], Gq[4:] / loop_gains(p)[4:], atol=1e-12)


def _stacked_regressor() -> np.ndarray:
    # 300 random samples (angles over the full circle, |mu| <= 2, |v| <= 3)
    # stacked to a 2100 x 12 matrix.
    rng = np.random.default_rng(2024)
    return np.vstack(
        [regressor(_random_q(rng), rng.uniform(-2, 2, 7), rng.uniform(-3, 3, 7), 9.81) for _ in range(300)]
    )


def test_regressor_is_full_rank():
    # Every base parameter is identifiable from (q, mu, mu_dot) data: the set
    # is minimal (the joint-2 armature Ia2, whose column equalled D2's, is
    # folded into D2).
    Y = _stacked_regressor()
    assert Y.shape == (2100, N_BASE)
    assert N_BASE == 12
    assert np.linalg.matrix_rank(Y) == N_BASE == 12


def test_regressor_rank_and_conditioning():
    # What is identifiable, and how well. D2 (pitch inertia of links 2+3
    # about joint 2, plus the joint-2 armature) enters Mq only as Mq[q2, q2],
    # because the absolute pitch a equals q2 (link 1 does not pitch); the
    # armature Ia2 sits at the same place, which is why it is not a separate
    # column. Link-1 and joint-3 armatures are separable: J_phi also acts on
    # psi (phi = psi + q1) and D3 on q2 (b = q2 + q3), while Ia1 and Ia3 act
    # on their joint only.
    #
    # Measured with this seed: rank 12 of 12, condition number 11.2 raw
    # (columns in SI units, singular values 221 ... 19.8) and 3.1 after
    # scaling each column to unit norm (singular values 1.56 ... 0.51); the
    # 10 parameters before the armature alone: 8.9 and 2.6. This is rich
    # excitation; flight-like data (joints within ~1 rad of the zero pose,
    # |mu| ~ 0.3-0.5) gave ~77 raw / ~10 scaled in a trial with the 10
    # parameters, so real logs will be worse.
    Y = _stacked_regressor()
    assert Y.shape == (2100, 12)
    assert np.linalg.matrix_rank(Y) == 12
    # no two columns are parallel (the former D2 / Ia2 pair was); the largest
    # |cosine| between two columns is 0.62 with this seed
    Yn = Y / np.linalg.norm(Y, axis=0)
    gram = np.abs(Yn.T @ Yn - np.eye(12))
    assert np.max(gram) < 0.99, np.max(gram)
    cond_raw = np.linalg.cond(Y)
    cond_scaled = np.linalg.cond(Yn)
    print(f"regressor 2100 x 12: cond raw {cond_raw:.3g}, column-scaled {cond_scaled:.3g}")
    assert cond_raw < 20.0, cond_raw
    assert cond_scaled < 5.0, cond_scaled


# --------------------------------------------------------- validation


@pytest.mark.parametrize(
    ("changes", "field"),
    [
        ({"m0": -2.5}, "m0"),
        ({"m1": -0.1}, "m1"),
        ({"m3": -0.01}, "m3"),
        ({"I0": 0.0}, "I0"),
        ({"l2": -0.26}, "l2"),
        ({"c2": -0.1}, "c2"),
        ({"kv": (1.0,) * 6}, "kv"),
        ({"kv": (1.0,) * 8}, "kv"),
        ({"kv": (1.0, 1.0, 1.0, 1.0, 1.0, -1.0, 1.0)}, "kv"),
        ({"kv_joints": (1.0, 1.0)}, "kv_joints"),
        ({"vehicle_bandwidth": (1.0, 1.0, 1.0)}, "vehicle_bandwidth"),
        ({"I2": (1e-5, 1e-5)}, "I2"),
        ({"armature": (0.01, 0.01)}, "armature"),
        ({"armature": (0.01, -0.01, 0.005)}, "armature"),
    ],
)
def test_model_params_validation_names_the_field(changes, field):
    with pytest.raises(ValueError, match=rf"ModelParams\.{field}\b"):
        ModelParams(**changes)


def test_model_params_default_kv_from_bandwidth():
    # Vehicle Kv = bandwidth x zero-pose inertia; joints from kv_joints.
    p = DEFAULT
    inertia = zero_pose_inertia(p)
    np.testing.assert_allclose(loop_gains(p)[:4], np.array(p.vehicle_bandwidth) * inertia[:4])
    np.testing.assert_allclose(loop_gains(p)[4:], p.kv_joints)
    np.testing.assert_allclose(inertia[:3], p.m_total)


# ------------------------------------------------------------ docs


def test_docs_model_example_runs():
    # docs/model.md carries a python example; it must keep running.
    from pathlib import Path

    text = (Path(__file__).resolve().parents[1] / "docs" / "model.md").read_text()
    blocks = text.split("```python\n")[1:]
    assert blocks, "no python example in docs/model.md"
    for block in blocks:
        exec(compile(block.split("```")[0], "docs/model.md", "exec"), {})
