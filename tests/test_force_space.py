"""`physalpaca.ForceSpaceEstimator` against an independent NumPy reference of
the force-space rows (docs/design.md, "Force space"): the rows, the posterior
(batch conjugate formula), the 2-dimensional Student-t against scipy, the
filter, run / run_batch / update agreement, pickling and refusals."""

import math
import pickle

import numpy as np
import pytest
from scipy import stats

import physalpaca
from conftest import assert_student_t_intervals

G, DT, MC = 9.81, 0.05, 1.0


def wrap(a):
    return (a + math.pi) % (2 * math.pi) - math.pi


def ref_pole_quadrature(s, n, a, coupling):
    """The pole row's left side by quadrature inside the step: θ(t) the cubic
    Hermite interpolant of θ, ω at both ends, 3-point Gauss–Legendre averages,
    ẍ(t) = a + c·(u(t) − avg u) with u = d(ω cos θ)/dt, the covariance by parts."""
    th0, w0, w1 = s[2], s[3], n[3]
    th1 = th0 + wrap(n[2] - s[2])
    nodes, weights = np.polynomial.legendre.leggauss(3)
    mean_cos = mean_sin = mean_w2sc = 0.0
    for x, wt in zip((nodes + 1) / 2, weights / 2):
        theta = ((2 * x**3 - 3 * x**2 + 1) * th0 + (x**3 - 2 * x**2 + x) * DT * w0
                 + (3 * x**2 - 2 * x**3) * th1 + (x**3 - x**2) * DT * w1)
        omega = np.polyval(np.polyder([2, -3, 0, 1]), x) * th0 / DT + np.polyval([3, -4, 1], x) * w0 \
            + np.polyval([-6, 6, 0], x) * th1 / DT + np.polyval([3, -2, 0], x) * w1
        mean_cos += wt * math.cos(theta)
        mean_sin += wt * math.sin(theta)
        mean_w2sc += wt * omega**2 * math.sin(theta) * math.cos(theta)
    c0, c1 = math.cos(s[2]), math.cos(n[2])
    mean_u = (w1 * c1 - w0 * c0) / DT
    cov_u_cos = (w1 * c1**2 - w0 * c0**2) / DT + mean_w2sc - mean_u * mean_cos
    return -(a * mean_cos + coupling * cov_u_cos + G * mean_sin)


def ref_coupling(mean):
    """−m_p·l/(m_c + m_p) from θ's mean: −θ₁/(m_c + θ₀), clamped to [−θ₃, 0]."""
    mass, ratio = MC + mean[0], mean[1] / (MC + mean[0])
    return -min(max(ratio, 0.0), mean[3]) if mass > 0 and mean[3] > 0 else 0.0


def ref_rows(s, f, n, coupling=None):
    """(Phi (2, 6), y (2,)) of one transition, from the design's equations:
    the pole row in its midpoint form, or by quadrature with `coupling`."""
    a, alpha = (n[1] - s[1]) / DT, (n[3] - s[3]) / DT
    dth = wrap(n[2] - s[2])
    th = s[2] + dth / 2
    x = dth / 2
    sinc = math.sin(x) / x if abs(x) > 1e-8 else 1.0
    moment = (n[3] * math.cos(n[2]) - s[3] * math.cos(s[2])) / DT
    v0, v1 = s[1], n[1]
    sign = (abs(v1) - abs(v0)) / (v1 - v0) if v1 != v0 else float(np.sign(v0))  # mean of sgn v, v linear
    phi = np.array([[a, moment, (v0 + v1) / 2, 0, 0, sign], [0, 0, 0, alpha, dth / DT, 0]])
    pole = (-(a * math.cos(th) + G * math.sin(th)) * sinc if coupling is None
            else ref_pole_quadrature(s, n, a, coupling))
    y = np.array([f - MC * a, pole])
    return phi, y


def ref_prior():
    """θ = [m_p, m_p·l, b_c, l, β, μ_c] of independent uniforms m_p ∈ [0.1, 0.5],
    l ∈ [0.5, 1.5], b_c, β, μ_c ∈ [0, 1]."""
    em, vm, el, vl = 0.3, 0.4**2 / 12, 1.0, 1.0 / 12
    mean = np.array([em, em * el, 0.5, el, 0.5, 0.5])
    cov = np.diag([vm, (vm + em**2) * (vl + el**2) - (em * el) ** 2, 1 / 12, vl, 1 / 12, 1 / 12])
    cov[0, 1] = cov[1, 0] = vm * el
    cov[1, 3] = cov[3, 1] = em * vl
    return mean, cov


NOISE = np.diag([1.39e-3, 1.20e-3])


@pytest.fixture(scope="module")
def data():
    plant = physalpaca.CartPole(pole_mass=0.25, pole_length=1.1, dt=DT, substeps=4, cart_friction=0.4,
                                pivot_damping=0.02)
    rng = np.random.default_rng(3)
    forces = 6 * np.sin(0.6 * np.arange(120)) + rng.normal(0, 2, 120)
    states = plant.rollout([0.0, 0.0, 2.0, 0.0], forces) + rng.normal(0, 1e-3, (121, 4))
    return states, forces


def test_observed_rows_match_the_reference(data):
    states, forces = data
    est = physalpaca.ForceSpaceEstimator(smoothing="none", pole_row="midpoint")
    assert est.pole_row == "midpoint"
    out = est.run(states, forces)
    ref = np.array([ref_rows(states[k], forces[k], states[k + 1])[1] for k in range(len(forces))])
    np.testing.assert_allclose(out["observed"], ref, rtol=1e-12, atol=1e-12)


def test_quadrature_rows_and_their_coupling_match_the_reference(data):
    """The default pole row: the quadrature with the coupling from the
    posterior mean before each step, against the batch information form run
    alongside (known noise, K = 1, so the mixture mean is the mean)."""
    states, forces = data
    est = physalpaca.ForceSpaceEstimator(smoothing="none", noise="known", process_noise=0.0)
    assert est.pole_row == "quadrature" and physalpaca.ForceSpaceEstimator(basis="force-learned").pole_row == "midpoint"
    out = est.run(states, forces)
    mean0, cov0 = ref_prior()
    prec, info = np.linalg.inv(cov0), np.linalg.solve(cov0, mean0)
    inv_noise, mean, ys = np.linalg.inv(NOISE), mean0, []
    for k in range(len(forces)):
        phi, y = ref_rows(states[k], forces[k], states[k + 1], ref_coupling(mean))
        ys.append(y)
        prec += phi.T @ inv_noise @ phi
        info += phi.T @ inv_noise @ y
        mean = np.linalg.solve(prec, info)
    np.testing.assert_allclose(out["observed"], np.array(ys), rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(est.posterior()[0], mean, rtol=1e-9, atol=1e-12)
    # The correction is small but not nothing: it is what the midpoint form leaves out.
    mid = np.array([ref_rows(states[k], forces[k], states[k + 1])[1] for k in range(len(forces))])
    gap = np.abs(out["observed"][:, 1] - mid[:, 1])
    assert gap.max() > 1e-4 and gap.max() < 0.05 * np.abs(mid[:, 1]).max()
    np.testing.assert_array_equal(out["observed"][:, 0], mid[:, 0])


def test_binomial_filter_is_the_causal_1_2_1_average(data):
    states, forces = data
    out = physalpaca.ForceSpaceEstimator(smoothing="binomial", pole_row="midpoint").run(states, forces)
    raw = np.array([ref_rows(states[k], forces[k], states[k + 1])[1] for k in range(len(forces))])
    np.testing.assert_allclose(out["observed"][0], raw[0], atol=1e-12)
    np.testing.assert_allclose(out["observed"][1], (raw[0] + raw[1]) / 2, atol=1e-12)
    np.testing.assert_allclose(out["observed"][2:], (raw[:-2] + 2 * raw[1:-1] + raw[2:]) / 4, atol=1e-12)


def test_integral_filter_sums_the_cart_row_and_smooths_the_pole_row(data):
    """The integral filter: the cart row summed over the last 8 transitions
    (its noise telescopes), the pole row the (1,2,1)/4 filter's."""
    states, forces = data
    est = physalpaca.ForceSpaceEstimator(pole_row="midpoint", smoothing="integral")
    assert est.smoothing == "integral" and physalpaca.ForceSpaceEstimator(basis="force-learned").smoothing == "binomial"
    out = est.run(states, forces)
    raw = np.array([ref_rows(states[k], forces[k], states[k + 1])[1] for k in range(len(forces))])
    cart = np.array([raw[k - 7:k + 1, 0].sum() for k in range(7, len(raw))])
    np.testing.assert_allclose(out["observed"][7:, 0], cart, rtol=1e-11, atol=1e-9)
    # Until 8 transitions are held, both rows go through the (1,2,1)/4 filter.
    np.testing.assert_allclose(out["observed"][2:7, 0], (raw[:5, 0] + 2 * raw[1:6, 0] + raw[2:7, 0]) / 4, atol=1e-12)
    np.testing.assert_allclose(out["observed"][2:, 1], (raw[:-2, 1] + 2 * raw[1:-1, 1] + raw[2:, 1]) / 4, atol=1e-12)


SENSOR_VAR = 1e-6  # the core's SENSOR_NOISE_VAR: σ = 1e-3 on each of v, θ, ω


def ref_noise_jacobians(s, n, theta, coupling):
    """(start, end), each (2, 4): the sensitivity of the rows' residual y − Φθ
    to the readings of x, v, θ, ω at the transition's start and end, the cart
    row in closed form, the pole row's left side by central differences."""
    t0, t1, t2, t3, t4 = theta[:5]
    start, end = np.zeros((2, 4)), np.zeros((2, 4))
    mass = MC + t0
    start[0, 1], end[0, 1] = mass / DT - t2 / 2, -mass / DT - t2 / 2
    start[0, 2], end[0, 2] = -t1 * s[3] * math.sin(s[2]) / DT, t1 * n[3] * math.sin(n[2]) / DT
    start[0, 3], end[0, 3] = t1 * math.cos(s[2]) / DT, -t1 * math.cos(n[2]) / DT

    def lhs(s, n):
        a = (n[1] - s[1]) / DT
        return ref_pole_quadrature(s, n, a, coupling) - t3 * (n[3] - s[3]) / DT - t4 * wrap(n[2] - s[2]) / DT

    start[1], end[1] = central_differences(lhs, s, n)
    return start, end


def central_differences(f, s, n, h=1e-6):
    """(start, end), each f's shape + (4,): the derivatives of f(s, n) in the
    readings of x, v, θ, ω at the transition's start and end (x left at zero),
    by central differences."""
    shape = np.shape(f(np.array(s, float), np.array(n, float)))
    start, end = np.zeros(shape + (4,)), np.zeros(shape + (4,))
    for j in (1, 2, 3):
        for at, jac in ((0, start), (1, end)):
            p, m = [np.array(s, float), np.array(n, float)], [np.array(s, float), np.array(n, float)]
            p[at][j] += h
            m[at][j] -= h
            jac[..., j] = (f(*p) - f(*m)) / (2 * h)
    return start, end


def ref_take(states, forces, k, mean, rows, ys, jacs, regs=None):
    """Appends transition k's reference rows and their sensitivities to the
    sensor noise (and, given ``regs``, the regressors'), at the coupling and
    θ of ``mean`` (the belief before the transition)."""
    c = ref_coupling(mean)
    phi, y = ref_rows(states[k], forces[k], states[k + 1], c)
    rows.append(phi)
    ys.append(y)
    jacs.append(ref_noise_jacobians(states[k], states[k + 1], mean, c))
    if regs is not None:
        regs.append(ref_regressor_jacobians(states[k], states[k + 1], c))


def ref_rows_noise_cov(jacs):
    """The covariance of the rows' noise, block-tridiagonal: each transition's
    from the sensor noise at both its ends, and consecutive transitions
    sharing the readings between them."""
    m = 2 * len(jacs)
    omega = np.zeros((m, m))
    for i, (js, je) in enumerate(jacs):
        omega[2 * i:2 * i + 2, 2 * i:2 * i + 2] = SENSOR_VAR * (js @ js.T + je @ je.T)
        if i:  # shares the readings at its start with the last row's end
            b = SENSOR_VAR * js @ jacs[i - 1][1].T
            omega[2 * i:2 * i + 2, 2 * i - 2:2 * i] = b
            omega[2 * i - 2:2 * i, 2 * i:2 * i + 2] = b.T
    return omega


def test_whitened_posterior_is_the_gls_of_the_propagated_sensor_noise(data):
    """Smoothing "whiten", K = 1, known noise, no process noise:
    after every step the posterior is the generalized least squares of the raw
    rows under the sensor noise propagated through them, each transition's
    sensitivities at the mean before it, consecutive rows sharing the readings
    between them (a block-tridiagonal covariance) over the whole run: with one
    hypothesis, which assumes no change, the whitening never restarts. With
    change detection (K = 4) it restarts every 8 transitions."""
    states, forces = data
    assert physalpaca.ForceSpaceEstimator().smoothing == "compensated"
    est = physalpaca.ForceSpaceEstimator(noise="known", process_noise=0.0, smoothing="whiten")
    assert est.smoothing == "whiten" and est.process_noise_units == "scale"
    steps = 20
    out = est.run(states[:steps + 1], forces[:steps])
    mean0, cov0 = ref_prior()
    prec0 = np.linalg.inv(cov0)
    mean, rows, ys, jacs = mean0, [], [], []
    for k in range(steps):
        ref_take(states, forces, k, mean, rows, ys, jacs)
        omega = ref_rows_noise_cov(jacs)  # the k + 1 rows'
        x, yy = np.vstack(rows), np.concatenate(ys)
        w = np.linalg.inv(omega)
        prec = prec0 + x.T @ w @ x
        mean = np.linalg.solve(prec, prec0 @ mean0 + x.T @ w @ yy)
    got_mean, got_cov = est.posterior()
    np.testing.assert_allclose(got_mean, mean, rtol=1e-7, atol=1e-10)
    np.testing.assert_allclose(got_cov, np.linalg.inv(prec), rtol=1e-6, atol=1e-14)
    # The rows absorbed are the raw ones at the start only; under change
    # detection at every restart.
    raw = np.array(ys)
    np.testing.assert_allclose(out["observed"][0], raw[0], rtol=1e-12, atol=1e-12)
    assert np.all(np.abs(out["observed"][[8, 16]] - raw[[8, 16]]) > 1e-9 * np.abs(raw[[8, 16]]))
    k4 = physalpaca.ForceSpaceEstimator(noise="known", process_noise=0.0, smoothing="whiten", max_hypotheses=4)
    seen = k4.run(states[:steps + 1], forces[:steps])["observed"]
    # (the cart row: the pole row's coupling comes from each belief's own mean)
    np.testing.assert_allclose(seen[[0, 8, 16], 0], raw[[0, 8, 16], 0], rtol=1e-12, atol=1e-12)
    assert np.all(np.abs(seen[[7, 9], 0] - raw[[7, 9], 0]) > 1e-9 * np.abs(raw[[7, 9], 0]))
    # Without the correlation between consecutive rows the posterior would differ.
    assert np.max(np.abs(np.diag(got_cov) / np.diag(np.linalg.inv(prec0 + x.T @ np.diag(1 / np.diag(omega)) @ x)) - 1)) > 0.1


def ref_regressor_jacobians(s, n, coupling):
    """(start, end), each (2, 6, 4): the sensitivity of the rows' regressors Φ to
    the readings of x, v, θ, ω at the transition's start and end, by central
    differences of the reference rows."""
    return central_differences(lambda s, n: ref_rows(s, 0.0, n, coupling)[0], s, n)


def test_compensated_posterior_is_the_bias_compensated_gls(data):
    """Smoothing "compensated", K = 1, known noise, no process noise: after
    every step the posterior mean is the generalized least squares of the
    whitened test above with its expected errors-in-variables score removed,
    E[δΦᵀ Ω⁻¹ δr] = Σ over the rows' shared readings of the regressors' and
    the residual's sensitivities (bias-compensated least squares), and the
    covariance is the GLS one."""
    states, forces = data
    est = physalpaca.ForceSpaceEstimator(noise="known", process_noise=0.0, smoothing="compensated")
    steps = 20
    est.run(states[:steps + 1], forces[:steps])
    mean0, cov0 = ref_prior()
    prec0 = np.linalg.inv(cov0)
    mean, rows, ys, jacs, regs = mean0, [], [], [], []
    beta_before, removed = np.zeros(6), np.zeros(6)
    for k in range(steps):
        ref_take(states, forces, k, mean, rows, ys, jacs, regs)
        m = 2 * (k + 1)
        omega, cross = ref_rows_noise_cov(jacs), np.zeros((6, m, m))  # cross[q][a, b] = E[δΦ_aq δr_b]
        for i, ((js, je), (gs, ge)) in enumerate(zip(jacs, regs)):
            a = slice(2 * i, 2 * i + 2)
            for q in range(6):
                cross[q][a, a] = SENSOR_VAR * (gs[:, q] @ js.T + ge[:, q] @ je.T)
            if i:
                b, (js0, je0), (gs0, ge0) = slice(2 * i - 2, 2 * i), jacs[i - 1], regs[i - 1]
                for q in range(6):
                    cross[q][a, b] = SENSOR_VAR * gs[:, q] @ je0.T
                    cross[q][b, a] = SENSOR_VAR * ge0[:, q] @ js.T
        x, yy = np.vstack(rows), np.concatenate(ys)
        w = np.linalg.inv(omega)
        beta = np.array([np.sum(w * cross[q]) for q in range(6)])
        prec = prec0 + x.T @ w @ x
        # This step's score (the batch total's increment), at most 0.1 sd of
        # the belief along it (MAX_COMPENSATION_SD).
        step = beta - beta_before
        size = math.sqrt(step @ np.linalg.solve(prec, step))
        removed = removed + step * min(1.0, 0.1 / size)
        beta_before = beta
        mean = np.linalg.solve(prec, prec0 @ mean0 + x.T @ w @ yy - removed)
    got_mean, got_cov = est.posterior()
    np.testing.assert_allclose(got_cov, np.linalg.inv(prec), rtol=1e-6, atol=1e-14)
    np.testing.assert_allclose(got_mean, mean, rtol=1e-7, atol=1e-10)
    # The compensation is not negligible here: it moves the mean by more than the tolerance.
    plain = np.linalg.solve(prec, prec0 @ mean0 + x.T @ w @ yy)
    assert np.max(np.abs(plain - mean) / np.sqrt(np.diag(np.linalg.inv(prec)))) > 1e-3
    # ... and the limit was met on some steps (the prior's P at the start).
    assert not np.allclose(removed, beta)


def test_known_noise_posterior_is_the_batch_formula(data):
    states, forces = data
    est = physalpaca.ForceSpaceEstimator(smoothing="none", pole_row="midpoint", noise="known", process_noise=0.0)
    est.run(states, forces)
    mean0, cov0 = ref_prior()
    prec, info = np.linalg.inv(cov0), np.linalg.solve(cov0, mean0)
    inv_noise = np.linalg.inv(NOISE)
    for k in range(len(forces)):
        phi, y = ref_rows(states[k], forces[k], states[k + 1])
        prec += phi.T @ inv_noise @ phi
        info += phi.T @ inv_noise @ y
    cov = np.linalg.inv(prec)
    mean, got_cov = est.posterior()
    np.testing.assert_allclose(mean, cov @ info, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(got_cov, cov, rtol=1e-8, atol=1e-16)


def test_scaled_first_step_is_the_bivariate_student_t(data):
    states, forces = data
    a0 = b0 = 2.0
    est = physalpaca.ForceSpaceEstimator(smoothing="none", noise="scaled", scale_shape=a0, scale_rate=b0,
                                         scale_discount=1.0, process_noise=0.0)
    u = est.update(states[0], forces[0], states[1])
    mean0, cov0 = ref_prior()
    phi, y = ref_rows(states[0], forces[0], states[1], ref_coupling(mean0))
    scale = (b0 / a0) * (phi @ cov0 @ phi.T + NOISE)
    want = stats.multivariate_t(loc=phi @ mean0, shape=scale, df=2 * a0).logpdf(y)
    assert u["log_likelihood"] == pytest.approx(want, rel=1e-10)
    assert u["dof"] == 2 * a0
    # pred_cov is the covariance: scale·ν/(ν − 2).
    np.testing.assert_allclose(u["pred_cov"], scale * (2 * a0) / (2 * a0 - 2), rtol=1e-12)


def test_row_intervals_are_the_predictives_quantiles(data):
    """K = 1: each row's Student-t 5%/95% quantiles (scipy's t.ppf, to the
    Cornish-Fisher expansion's 3e-4). K = 16: narrower than the moment-matched
    ± 1.645 sd in most steps, the young hypotheses' spread being in pred_cov."""
    states, forces = data
    assert_student_t_intervals(physalpaca.ForceSpaceEstimator().run(states, forces))
    r = physalpaca.ForceSpaceEstimator(max_hypotheses=16).run(states, forces)
    gauss = 2 * 1.6448536269514722 * np.sqrt(np.diagonal(r["pred_cov"], axis1=1, axis2=2))
    assert (r["pred_lo"] < r["pred_mean"]).all() and (r["pred_mean"] < r["pred_hi"]).all()
    assert ((r["pred_hi"] - r["pred_lo"])[20:] < gauss[20:]).mean() > 0.5


def test_run_update_and_run_batch_agree(data):
    states, forces = data
    a = physalpaca.ForceSpaceEstimator(max_hypotheses=16)
    b = physalpaca.ForceSpaceEstimator(max_hypotheses=16)
    run = a.run(states, forces)
    for k in range(len(forces)):
        u = b.update(states[k], forces[k], states[k + 1])
    for key in ("pred_lo", "pred_hi", "params_mean", "params_median", "params_lo", "params_hi", "friction", "change_prob",
                "noise_scale"):
        np.testing.assert_array_equal(run[key][-1], u[key])
    batch = physalpaca.ForceSpaceEstimator(max_hypotheses=16).run_batch(np.stack([states, states]),
                                                                        np.stack([forces, forces]))
    for key, v in run.items():
        np.testing.assert_array_equal(batch[key][1], v)
    assert a.count == b.count == len(forces)


def test_the_force_space_medians_stay_inside_the_interval_where_the_mean_leaves_it():
    """K = 16 on a long run without a change: the fresh hypotheses, each with the hazard's weight and a mean
    near the prior, pull the mixture mean out of the 90% interval; the median stays inside, and nearer the truth,
    and so does the friction's."""
    rng = np.random.default_rng(5)
    T, truth = 600, np.array([0.25, 1.1])
    t = np.arange(T) * 0.02
    forces = 5.0 * np.sin(1.1 * t) + 3.0 * np.sin(3.7 * t + 0.4) + 2.0 * np.sign(np.sin(0.7 * t))
    friction = np.array([0.3, 0.02])  # b_c, b_p
    plant = physalpaca.CartPole(*truth, substeps=4, cart_friction=friction[0], pivot_damping=friction[1])
    clean = plant.rollout([0.0, 0.0, 0.2, 0.0], forces)
    states = clean + 1e-3 * rng.standard_normal(clean.shape)
    # The shared default hazard 0.01 (the physics block's own 0.001 gives the fresh hypotheses a tenth of the weight).
    est = physalpaca.ForceSpaceEstimator(max_hypotheses=16, hazard=0.01)
    out = est.run(states, forces)
    med, mean, lo, hi = (out[k][100:] for k in ("params_median", "params_mean", "params_lo", "params_hi"))
    assert ((lo <= med) & (med <= hi)).all()
    assert ((mean < lo) | (mean > hi)).mean() > 0.5
    assert np.median(np.abs(med / truth - 1)) < 0.5 * np.median(np.abs(mean / truth - 1))
    # The friction read-out is the mixture's median too: nearer than the mixture mean's [θ₂, θ₄·θ₁].
    theta = est.posterior()[0]
    by_mean = np.array([theta[2], theta[4] * theta[1]])
    assert np.all(np.abs(out["friction"][-1] - friction) < 0.5 * np.abs(by_mean - friction))
    one_est = physalpaca.ForceSpaceEstimator(max_hypotheses=1)
    one = one_est.run(states, forces)
    np.testing.assert_array_equal(one["params_median"], one["params_mean"])
    theta = one_est.posterior()[0]
    np.testing.assert_array_equal(one["friction"][-1], [theta[2], theta[4] * theta[1]])


def test_recovers_the_pole_and_friction(data):
    states, forces = data
    est = physalpaca.ForceSpaceEstimator(max_hypotheses=16)
    out = est.run(states, forces)
    m_p, l = out["params_mean"][-1]
    assert abs(m_p / 0.25 - 1) < 0.02 and abs(l / 1.1 - 1) < 0.01
    lo, hi = out["params_lo"][-1], out["params_hi"][-1]
    assert np.all(lo < hi)
    assert abs(est.friction_estimate()[0] - 0.4) < 0.1
    assert not out["change_detected"].any()


def test_pickle_continues_exactly(data):
    states, forces = data
    est = physalpaca.ForceSpaceEstimator(max_hypotheses=4, smoothing="binomial", pole_row="midpoint")
    est.run(states[:61], forces[:60])
    back = pickle.loads(pickle.dumps(est))
    assert back.max_hypotheses == 4 and back.count == 60 and back.smoothing == "binomial"
    assert back.pole_row == "midpoint"
    a, b = est.run(states[60:], forces[60:]), back.run(states[60:], forces[60:])
    for key in a:
        np.testing.assert_array_equal(a[key], b[key])
    with pytest.raises(physalpaca.StateError):
        physalpaca.ForceSpaceEstimator(max_hypotheses=16).restore_state(est.state_bytes())
    bad = bytearray(est.state_bytes())
    bad[len(bad) // 2] ^= 1
    with pytest.raises(physalpaca.StateError):
        est.restore_state(bytes(bad))


def test_refusals_name_the_argument_and_change_nothing(data):
    states, forces = data
    est = physalpaca.ForceSpaceEstimator(max_hypotheses=16)
    est.run(states[:11], forces[:10])
    before = est.state_bytes()
    with pytest.raises(physalpaca.InvalidInputError, match="state"):
        est.update([np.nan, 0, 0, 0], 1.0, states[1])
    with pytest.raises(physalpaca.InvalidInputError, match="states"):
        est.run(states[:5], forces[:5])
    bad = states[:11].copy()
    bad[7, 1] = np.inf
    with pytest.raises(physalpaca.InvalidInputError, match="step 6"):
        est.run(bad, forces[:10])
    assert est.state_bytes() == before
    for kwargs, name in [({"smoothing": "median"}, "smoothing"), ({"pole_row": "exact"}, "pole_row"),
                         ({"max_hypotheses": 3}, "max_hypotheses"),
                         ({"noise_shape": "none"}, "noise_shape"), ({"hazard": 2.0}, "hazard"),
                         ({"dt": -1.0}, "dt"), ({"process_noise_units": "relative"}, "process_noise_units")]:
        with pytest.raises(physalpaca.InvalidInputError, match=name):
            physalpaca.ForceSpaceEstimator(**kwargs)
    # The named choices also come through Estimator.pretrained's options.
    alt = physalpaca.Estimator.pretrained("force-physics", smoothing="integral", process_noise_units="absolute")
    assert (alt.smoothing, alt.process_noise_units) == ("integral", "absolute")
    with pytest.raises(physalpaca.InvalidInputError, match="smoothing"):
        physalpaca.Estimator.pretrained("force-physics", smoothing=3)
    learned = physalpaca.ForceSpaceEstimator(basis="force-learned")
    assert (learned.smoothing, learned.pole_row, learned.process_noise_units) == ("binomial", "midpoint", "absolute")
    with pytest.raises(TypeError, match="unexpected option"):
        physalpaca.ForceSpaceEstimator(friction=True)


def test_plugin_noise_keeps_the_prior_and_pickles(data):
    """noise="plugin": the scale is learned as with "scaled" but the
    covariance of θ is P itself, so the first step from the prior gives the
    same predictive (ŝ = b₀/a₀ = 1) and later ones differ."""
    states, forces = data
    kw = dict(smoothing="none", process_noise=0.0, scale_discount=1.0)
    plug = physalpaca.ForceSpaceEstimator(noise="plugin", **kw)
    conj = physalpaca.ForceSpaceEstimator(noise="scaled", **kw)
    assert plug.noise == "plugin" and conj.noise == "scaled"
    a, b = plug.run(states, forces), conj.run(states, forces)
    assert a["log_likelihood"][0] == pytest.approx(b["log_likelihood"][0], rel=1e-12)
    assert not np.allclose(a["log_likelihood"][5:], b["log_likelihood"][5:])
    np.testing.assert_array_equal(a["dof"], b["dof"])
    back = pickle.loads(pickle.dumps(plug))
    assert back.noise == "plugin"
    np.testing.assert_array_equal(back.posterior()[1], plug.posterior()[1])
    with pytest.raises(physalpaca.InvalidInputError, match="plugin"):
        physalpaca.ForceSpaceEstimator(noise="robust")


def test_next_state_prediction_residuals_and_the_learned_basis(data):
    """`predict` is the plant at the posterior mean (an independent NumPy RK4
    of it), linearized; `run` carries it before each step, and the residual
    of the rows against their predictive; the learned basis runs the same."""
    from conftest import ref_step

    states, forces = data
    est = physalpaca.ForceSpaceEstimator(max_hypotheses=4)
    out = est.run(states, forces)
    np.testing.assert_allclose(out["residual"], out["observed"] - out["pred_mean"], rtol=0, atol=1e-12)
    s, f = states[-1], 3.0
    mean, cov = est.predict(s, f)
    theta = est.posterior()[0]
    m_p, l = theta[1] / theta[3], theta[3]
    want = ref_step(s, f, m_p=m_p, l=l, m_c=MC + theta[0] - m_p, b_c=theta[2], b_p=theta[4] * theta[1],
                    mu=max(theta[5], 0.0), dt=DT, substeps=4)
    np.testing.assert_allclose(mean, want, rtol=0, atol=1e-12)
    assert np.allclose(cov, cov.T) and np.all(np.linalg.eigvalsh(cov) > -1e-15)
    # The truth (noise-free plant) is close: 0.25 kg, 1.1 m, b_c 0.4, b_p 0.02
    # (1.3e-3 rad/s off in ω after these 120 transitions, l read 0.14% short).
    truth = ref_step(s, f, m_p=0.25, l=1.1, b_c=0.4, b_p=0.02, dt=DT, substeps=4)
    assert np.abs(mean - truth).max() < 2e-3
    # run's pred_state is predict's before each step (replayed on a copy).
    for k in (1, 50, 119):
        replay = physalpaca.ForceSpaceEstimator(max_hypotheses=4)
        replay.run(states[:k + 1], forces[:k])
        np.testing.assert_allclose(out["pred_state"][k], replay.predict(states[k], forces[k])[0], rtol=1e-12,
                                   atol=1e-12)
        np.testing.assert_allclose(out["pred_state_cov"][k], replay.predict(states[k], forces[k])[1], rtol=1e-9,
                                   atol=1e-15)
    with pytest.raises(physalpaca.InvalidInputError, match="state"):
        est.predict(np.zeros(3), 1.0)
    learned = physalpaca.ForceSpaceEstimator(basis="force-learned")
    lout = learned.run(states, forces)
    assert lout["pred_state"].shape == (120, 4) and lout["residual"].shape == (120, 2)
    assert np.abs(learned.predict(s, f)[0] - truth).max() < 1e-2


def test_estimator_pretrained_gives_the_force_space_estimators_by_name():
    states, forces = _plain_run()
    assert physalpaca.ForceSpaceEstimator.pretrained_names() == ["force-physics", "force-learned"]
    for name, basis in [("force-physics", None), ("force-learned", "force-learned")]:
        by_name = physalpaca.Estimator.pretrained(name, max_hypotheses=16, hazard=0.05, forgetting=0.999)
        direct = physalpaca.ForceSpaceEstimator(basis=basis, max_hypotheses=16, hazard=0.05, forgetting=0.999)
        assert isinstance(by_name, physalpaca.ForceSpaceEstimator) and by_name.variant == name
        a, b = by_name.run(states, forces), direct.run(states, forces)
        for key in a:
            np.testing.assert_array_equal(a[key], b[key], err_msg=f"{name}: {key}")
        # The options reach it: another hazard gives other change probabilities.
        other = physalpaca.Estimator.pretrained(name, max_hypotheses=16).run(states, forces)
        assert not np.array_equal(other["change_prob"], a["change_prob"])
    with pytest.raises(physalpaca.InvalidInputError, match="force-physics"):
        physalpaca.Estimator.pretrained("force")
    with pytest.raises(physalpaca.InvalidInputError, match="noise_shape"):
        physalpaca.Estimator.pretrained("force-physics", noise_shape="none")
    with pytest.raises(physalpaca.InvalidInputError, match="max_hypotheses"):
        physalpaca.Estimator.pretrained("force-learned", max_hypotheses=3)


def _plain_run(seed=12, steps=120):
    """A noisy multisine run of one pole with friction."""
    rng = np.random.default_rng(seed)
    plant = physalpaca.CartPole(pole_mass=0.3, pole_length=0.8, cart_friction=0.3, dt=0.05, substeps=4)
    t = 0.05 * np.arange(steps)
    forces = 4.0 * np.sin(1.3 * t) + 3.0 * np.sin(3.1 * t + 1.0)
    states = plant.rollout([0.0, 0.0, 2.0, 0.0], forces) + rng.normal(0.0, 3e-3, (steps + 1, 4))
    return states, forces


def test_the_physics_block_runs_its_chosen_hazard_by_default(data):
    # FORCE_HAZARD = 0.001 for the physics block (chosen by train/scripts/force_choose_hazard.py's rule);
    # a learned basis keeps the shared default 0.01 (which the same rule picks for it). A switch mid-run makes the hazard matter.
    states, forces = data
    plant = physalpaca.CartPole(pole_mass=0.45, pole_length=0.7, dt=DT, substeps=4)
    tail = plant.rollout(states[-1], forces[:60])[1:]
    states, forces = np.concatenate([states, tail]), np.concatenate([forces, forces[:60]])

    def probs(**kw):
        return physalpaca.ForceSpaceEstimator(max_hypotheses=16, **kw).run(states, forces)["change_prob"]

    default = probs()
    np.testing.assert_array_equal(default, probs(hazard=0.001))
    assert np.max(np.abs(default - probs(hazard=0.01))) > 1e-3
    np.testing.assert_array_equal(physalpaca.Estimator.pretrained("force-physics", max_hypotheses=16)
                                  .run(states, forces)["change_prob"], default)
    learned = physalpaca.ForceSpaceEstimator(basis="force-learned", max_hypotheses=16)
    learned_01 = physalpaca.ForceSpaceEstimator(basis="force-learned", max_hypotheses=16, hazard=0.01)
    np.testing.assert_array_equal(learned.run(states, forces)["change_prob"],
                                  learned_01.run(states, forces)["change_prob"])
