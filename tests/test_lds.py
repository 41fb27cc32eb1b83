"""Properties of the dLDS maths (Eq. 6, 9-10, 13, 18-19, Appendix B)."""

import numpy as np
import torch
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from dldsctl.maths import lds, unit_fit

finite = st.floats(-50, 50, allow_nan=False, allow_infinity=False)


def params_from(values: np.ndarray, n: int, m: int) -> lds.EigenParams:
    t = torch.as_tensor(values, dtype=torch.float64)
    mm = n * m * m
    return lds.EigenParams(
        left=t[:mm].reshape(n, m, m),
        log_sigma=t[mm : mm + n * m].reshape(n, m),
        right=t[mm + n * m : 2 * mm + n * m].reshape(n, m, m),
        lam=t[2 * mm + n * m :].reshape(n, m),
    )


@settings(max_examples=60, deadline=None)
@given(arrays(np.float64, 2 * 2 * 9 + 2 * 2 * 3, elements=finite))
def test_eigenvalues_in_open_interval_for_any_parameters(values):
    r = lds.lds_matrix(params_from(values, 2, 3))
    assert torch.isfinite(r).all()
    eig = torch.linalg.eigvals(r)
    assert (eig.real < 0).all() and (eig.real > -1).all()
    assert (eig.imag.abs() < 1e-6).all()


@settings(max_examples=40, deadline=None)
@given(
    arrays(np.float64, 9 + 3 + 9 + 3, elements=st.floats(-2, 2)),
    arrays(np.float64, 3, elements=st.floats(-1, 1)),
    arrays(np.float64, 3, elements=st.floats(-1, 1)),
    arrays(np.float64, 3, elements=st.floats(-1, 1)),
    st.floats(0.1, 10),
)
def test_rollout_is_translation_and_scale_invariant(values, y0, goal, shift, scale):
    r = lds.lds_matrix(params_from(values, 1, 3))[0]
    y0, goal, shift = (torch.as_tensor(v)[None] for v in (y0, goal, shift))
    _, base = lds.euler_rollout(r, y0, goal, steps=8)
    _, moved = lds.euler_rollout(r, y0 + shift, goal + shift, steps=8)
    _, scaled = lds.euler_rollout(r, y0 * scale, goal * scale, steps=8)
    torch.testing.assert_close(moved, base + shift[:, None], atol=1e-9, rtol=1e-9)
    torch.testing.assert_close(scaled, base * scale, atol=1e-9, rtol=1e-9)


@settings(max_examples=30, deadline=None)
@given(arrays(np.float64, 9 + 3 + 9 + 3, elements=st.floats(-1, 1)))
def test_rollout_converges_to_the_goal(values):
    r = lds.lds_matrix(params_from(values, 1, 3))[0]
    y0 = torch.tensor([[0.3, -0.2, 0.5]], dtype=torch.float64)
    goal = torch.tensor([[0.1, 0.1, 0.1]], dtype=torch.float64)
    _, pos = lds.euler_rollout(r, y0, goal, steps=3000)
    assert torch.linalg.norm(pos[0, -1] - goal[0]) < 1e-3 * torch.linalg.norm(y0 - goal)


def test_rollout_applies_residuals_per_step():
    r = -0.5 * torch.eye(2, dtype=torch.float64)
    y0 = torch.zeros(1, 2, dtype=torch.float64)
    goal = torch.ones(1, 2, dtype=torch.float64)
    res = torch.tensor([[[0.1, 0.0], [0.0, -0.2]]], dtype=torch.float64)
    vel, pos = lds.euler_rollout(r, y0, goal, steps=2, dt=0.5, residual=res)
    torch.testing.assert_close(vel[0, 0], torch.tensor([0.6, 0.5], dtype=torch.float64))
    torch.testing.assert_close(pos[0, 1], torch.tensor([0.3, 0.25], dtype=torch.float64))
    expected_v1 = -0.5 * (pos[0, 1] - 1.0) + torch.tensor([0.0, -0.2], dtype=torch.float64)
    torch.testing.assert_close(vel[0, 1], expected_v1)


GOAL = np.array([0.1, 0.2, 0.3])


def known_system(rows: int = 200) -> tuple[np.ndarray, np.ndarray]:
    q = np.array([[1.0, 0.5, 0.0], [0.0, 1.0, 0.3], [0.2, 0.0, 1.0]])  # not orthogonal
    r = q @ np.diag([-0.05, -0.1, -0.2]) @ np.linalg.inv(q)
    y = [np.array([1.0, -1.0, 0.5])]
    for _ in range(rows - 1):
        y.append(r @ (y[-1] - GOAL) + y[-1])
    return r, np.array(y)


@settings(max_examples=40, deadline=None)
@given(
    arrays(np.float64, (3, 3), elements=st.floats(-0.5, 0.5)),
    arrays(np.float64, 3, elements=st.floats(-1, 1)),
)
def test_least_squares_recovers_any_matrix_from_noise_free_data(r, y0):
    y = [y0]
    for _ in range(12):
        y.append(r @ (y[-1] - GOAL) + y[-1])  # Eq. 3 with the attractor GOAL
    y = np.array(y)
    x = y[:-1] - GOAL
    # data that do not excite every direction make Eq. 6 (near) singular: not a case to test
    assume(np.linalg.cond(x) <= 1e6 and np.abs(x).max() <= 1e6)
    np.testing.assert_allclose(lds.least_squares_lds(y, goal=GOAL), r, atol=1e-6)


def test_least_squares_of_a_generated_trajectory_is_exact():
    r, y = known_system(rows=60)
    np.testing.assert_allclose(lds.least_squares_lds(y, goal=GOAL), r, atol=1e-10)
    assert lds.is_stable(lds.least_squares_lds(y, goal=GOAL))


def test_gradient_fit_recovers_a_known_stable_matrix():
    r, y = known_system()
    fit = unit_fit.fit_units([(0, len(y) - 1)], y)[0]
    assert np.linalg.norm(fit.r - r) / np.linalg.norm(r) < 1e-2
    np.testing.assert_allclose(sorted(fit.eigenvalues), [-0.2, -0.1, -0.05], atol=1e-3)


def test_a_still_trajectory_is_singular():
    y = np.ones((10, 3))
    try:
        lds.least_squares_lds(y)
    except lds.SingularTrajectoryError:
        return
    raise AssertionError("expected SingularTrajectoryError")


def test_equal_segments_follow_eq_15():
    segs = lds.equal_segments(101, 4)  # 100 transitions, 25 each
    assert segs == [(0, 25), (25, 50), (50, 75), (75, 100)]
    assert lds.equal_segments(10, 1) == [(0, 9)]


def test_auto_segments_find_the_switch_between_two_systems():
    rng = np.random.default_rng(0)
    r1 = np.diag([-0.2, -0.05, -0.1])
    r2 = np.array([[-0.1, 0.05, 0.0], [0.0, -0.3, 0.0], [0.02, 0.0, -0.15]])
    g1, g2 = np.array([1.0, 0.5, 0.0]), np.array([0.0, 1.0, 1.0])
    y = [rng.normal(size=3)]
    for t in range(120):
        r, g = (r1, g1) if t < 60 else (r2, g2)
        y.append(r @ (y[-1] - g) + y[-1])
    segs = lds.auto_segments(np.array(y), 2, candidates=120)
    assert abs(segs[0][1] - 60) <= 2


def test_no_optimiser_step_makes_r_unbounded():
    p = lds.init_params(2, 3, noise=0.1, seed=0)
    tensors = [p.left, p.log_sigma, p.right, p.lam]
    for t in tensors:
        t.requires_grad_(True)
    opt = torch.optim.SGD(tensors, lr=1e6)
    for _ in range(5):
        opt.zero_grad()
        (lds.lds_matrix(p) ** 2).sum().mul(-1).backward()  # push R to grow as fast as possible
        opt.step()
        r = lds.lds_matrix(p)
        assert torch.isfinite(r).all()
        assert torch.linalg.matrix_norm(r, ord=2).max() < np.exp(2 * lds.LOG_SIGMA_MAX)


def test_r_is_q_diag_lambda_q_inverse_by_plain_linear_algebra():
    """Eq. 10 / 17 for random parameters: lds_matrix equals Q · diag(Λ_s) · Q⁻¹ (Eq. 9) with Q
    from its factors and Q⁻¹ from torch.linalg.inv (not the parameterisation's own inverse)."""
    gen = torch.Generator().manual_seed(3)
    left, right = (torch.randn(4, 3, 3, generator=gen, dtype=torch.float64) for _ in range(2))
    log_sigma = torch.randn(4, 3, generator=gen, dtype=torch.float64)
    lam = torch.randn(4, 3, generator=gen, dtype=torch.float64)
    q, _ = lds.eigenvector_matrix(left, log_sigma, right)
    expected = q @ torch.diag_embed(lds.stable_eigenvalues(lam)) @ torch.linalg.inv(q)
    r = lds.lds_matrix(lds.EigenParams(left, log_sigma, right, lam))
    torch.testing.assert_close(r, expected, atol=1e-10, rtol=1e-8)
    assert float(torch.linalg.cond(q).max()) <= float(np.exp(2 * lds.LOG_SIGMA_MAX)) + 1e-6
