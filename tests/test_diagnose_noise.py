"""Noise models, prewhitening, spikes and the tests of the diagnosis on coloured noise (issue 13)."""

from types import SimpleNamespace
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

from semidae.core.diagnose import detect, noise, outliers
from semidae.core.diagnose.residuals import coloured_covariance

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from _corrupt import ar1_noise, corrupt  # noqa: E402


def _ar1(n, rho, seed):
    return ar1_noise(n, rho, np.random.default_rng(seed))


def test_ar1_recovered_and_order_by_bic():
    n, rho = 4000, 0.6
    x = _ar1(n, rho, 1)
    m = noise.fit_ar("H_m", [(x, np.ones(n, bool))], 0.2, 5.0, "auto")
    se = np.sqrt((1 - rho**2) / n)  # LS standard error of φ̂ for AR(1)
    assert m.p == 1 and abs(m.phi[0] - rho) < 4 * se
    assert abs(m.sigma_e - np.sqrt(1 - rho**2)) < 4 * np.sqrt(1 - rho**2) / np.sqrt(2 * n)
    assert abs(m.marginal_sigma_units() - 1.0) < 0.05
    # AR(1) autocorrelation ρ^k, correlation time dt (1/2 + ρ/(1 − ρ)), half-power frequency of 1/|1 − ρ z|²
    assert np.allclose(m.autocorrelation(5), m.phi[0] ** np.arange(6), atol=1e-9)
    assert m.correlation_time_s() == pytest.approx(0.2 * (0.5 + m.phi[0] / (1 - m.phi[0])), rel=1e-3)
    p = m.phi[0]
    f3 = np.arccos(1 - (1 - p) ** 2 / (2 * p)) / (2 * np.pi * 0.2)  # |1 − p e^{−iω}|² = 2 (1 − p)²
    assert m.bandwidth_hz() == pytest.approx(f3, abs=2.5 / 2000 / 0.2 / 2)
    white = noise.fit_ar("H_m", [(np.random.default_rng(2).standard_normal(n), np.ones(n, bool))], 0.2, 5.0, "auto")
    # auto: σ_e of a white channel from its residual (χ²_n: relative sd 1/√(2n)); white: the weights' σ
    assert white.p == 0 and abs(white.sigma_e - 1.0) < 4 / np.sqrt(2 * n) and white.sigma_estimated
    assert noise.fit_ar("H_m", [(1.3 * np.random.default_rng(2).standard_normal(n), np.ones(n, bool))], 0.2, 5.0,
                        "auto").sigma_e == pytest.approx(1.3 * white.sigma_e, rel=1e-12)
    forced = noise.fit_ar("H_m", [(1.3 * np.random.default_rng(2).standard_normal(n), np.ones(n, bool))], 0.2, 5.0,
                          "white")
    assert forced.sigma_e == 1.0 and not forced.sigma_estimated
    assert noise.fit_ar("H_m", [(x, np.ones(n, bool))], 0.2, 5.0, "white").p == 0
    assert noise.fit_ar("H_m", [(np.random.default_rng(2).standard_normal(n), np.ones(n, bool))], 0.2, 5.0,
                        "ar").p >= 1
    with pytest.raises(ValueError, match="noise_model"):
        noise.fit_ar("H_m", [(x, np.ones(n, bool))], 0.2, 5.0, "pink")


def test_ar_coefficient_corrected_for_the_projection_and_the_short_series():
    """AR(1) ρ = 0.9 noise on 2 channels of 151 samples with 6 smooth columns each projected out
    (what the library and initial states remove before the noise model is fitted): least squares
    then underestimates φ (the projection takes the slow part, and −(1 + 3φ)/n ≈ −0.025 on top),
    which leaves the whitened residual correlated and the score test alarming (9 of 50 null
    recordings before). The parametric-bootstrap correction must remove at least half of the
    shortfall, over 40 series, where the shortfall is more than 5 standard errors. It does not
    remove all of it: it solves E_φ[φ̂] = φ̂_observed per series, and E_φ[φ̂] flattens as φ → 1.
    White channels stay white (σ_e = 1) and the order choice is untouched."""
    m, rho, reps = 151, 0.9, 20
    t = np.linspace(0, 1, m)
    smooth = np.stack([np.cos(np.pi * k * t) for k in range(1, 7)], axis=1)
    explain = np.zeros((2 * m, 12))
    explain[:m, :6], explain[m:, 6:] = smooth, smooth
    rows, n_rows = [(0, "A_deg"), (0, "H_m")], [m, m]
    raw, fixed = [], []
    for seed in range(reps):
        x = np.concatenate([_ar1(m, rho, 100 + 2 * seed), _ar1(m, rho, 101 + 2 * seed)])
        kw = dict(sigma={"A_deg": 1.0, "H_m": 1.0}, mode="ar", explain=explain)
        a = noise.noise_models(x, rows, n_rows, [0.2], debias=False, **kw)
        b = noise.noise_models(x, rows, n_rows, [0.2], **kw)
        assert [b[c].bic for c in b] == [a[c].bic for c in a] and [b[c].p for c in b] == [a[c].p for c in a]
        raw += [a[c].phi[0] for c in a]
        fixed += [b[c].phi[0] for c in b]
    se = np.std(raw) / np.sqrt(len(raw))
    assert rho - np.mean(raw) > 5 * se, (np.mean(raw), se)
    assert abs(rho - np.mean(fixed)) < 0.5 * (rho - np.mean(raw)), (np.mean(fixed), np.mean(raw))
    w = np.random.default_rng(5).standard_normal(2 * m)
    white = noise.noise_models(w, rows, n_rows, [0.2], {"A_deg": 1.0, "H_m": 1.0}, "auto", explain)
    # σ_e of the projected residual, × K/(K − rank) for the 12 + 2 removed columns: ≈ 1 within χ² scatter
    assert all(v.p == 0 and abs(v.sigma_e - 1.0) < 4 / np.sqrt(2 * m) for v in white.values())


def test_whitened_series_is_white_and_outlier_rows_are_left_out():
    n = 3000
    x = _ar1(n, 0.8, 3)
    m = noise.NoiseModel("H_m", np.array([0.8]), 0.6, 5.0, 0.2, n)
    out = np.zeros(n, bool)
    out[[100, 2000]] = True
    pw = noise.Prewhitener([(0, "H_m")], [n], {"H_m": m}, out)
    e = pw(x)
    v = pw.valid
    assert not v[0] and not v[100] and not v[101] and v[102] and not v[2001]
    ev = e[v]
    r1 = np.corrcoef(ev[:-1], ev[1:])[0, 1]
    assert abs(r1) < 4 / np.sqrt(n) and abs(np.std(ev) - 1) < 0.05


def test_spikes_found_with_their_size_and_switch_transients_spared():
    rng = np.random.default_rng(4)
    m = 400
    alpha = np.repeat(rng.uniform(38, 65, m // 10), 10)
    r = _ar1(m, 0.5, 5)
    rows = [7, 150, 333]
    r[rows] += np.array([20.0, -20.0, 12.0])
    z, dev = outliers.spike_scores(r, alpha)
    assert set(np.where(np.abs(z) > outliers.OUTLIER_Z)[0]) == set(rows)
    assert np.allclose(dev[rows], [20.0, -20.0, 12.0], atol=3.0)
    # a sharp residual after every α switch (an actuator lag's transient) is dynamics, not a spike
    lag = np.zeros(m)
    sw = np.where(np.diff(alpha) != 0)[0] + 1
    lag[sw] = 15.0
    z2, _ = outliers.spike_scores(lag + rng.standard_normal(m), alpha)
    assert not (np.abs(z2[sw]) > outliers.OUTLIER_Z).any()
    sw_w, mask, listed = outliers.find_outliers(r, [(0, "A_deg")], [m], [SimpleNamespace(alpha_rad=alpha, name="x",
                                                                                     t0_s=0.0, dt_s=0.2)])
    assert mask.sum() == 3 and {o["row"] for o in listed} == set(rows)
    assert sw_w[150] == pytest.approx(np.sqrt(outliers.HUBER_K / abs(z[150])))
    assert {o["size_sigma"] for o in listed if o["row"] == 150} and listed[1]["size_sigma"] > 15  # recorded − local


def test_input_correlation_test_level_and_power():
    rng = np.random.default_rng(6)
    m = 300
    u = np.repeat(rng.uniform(38, 65, m // 10), 10) * np.pi / 180
    ps = [detect.input_correlation_test([(rng.standard_normal(m), np.ones(m, bool), u)])["p_value"]
          for _ in range(200)]
    # under the null the p-values are uniform (Kolmogorov–Smirnov at 1 %)
    assert stats.kstest(ps, "uniform").pvalue > 0.01
    e = rng.standard_normal(m) + 0.5 * np.roll((u - u.mean()) / u.std(), 2)
    assert detect.input_correlation_test([(e, np.ones(m, bool), u)])["reject"]


def test_coloured_covariance_is_the_variance_of_a_mean_of_ar1_noise():
    m, rho = 500, 0.7
    nm = noise.NoiseModel("H_m", np.array([rho]), np.sqrt(1 - rho**2), 1.0, 0.2, m)
    obj = SimpleNamespace(n_data=m, recs=[SimpleNamespace(observed={"H_m": np.zeros(m)})], noise={"H_m": nm})
    J = np.ones((m, 1))
    r = _ar1(m, rho, 7)
    cov = coloured_covariance(obj, r, J, np.array([[1.0 / m]]))
    k = np.arange(m)
    exact = (r @ r / m) * np.sum(rho ** np.abs(k[:, None] - k[None, :])) / m**2  # Var(mean) of AR(1)
    # lags beyond ρ^k < 0.001 are dropped: Σ_{k>L} 2ρ^k / Σ_k ρ^|k| ≲ 2e-3 of the sum here
    assert cov[0, 0] == pytest.approx(exact, rel=3e-3)
    assert cov[0, 0] > 4 * (r @ r / m) / m  # (1 + ρ)/(1 − ρ) ≈ 5.7 times the white-noise value


@pytest.mark.slow
def test_null_recording_with_coloured_noise_and_spikes_does_not_alarm():
    from semidae.core.data.synth import synthesize
    from semidae.core.diagnose.api import diagnose
    from semidae.core.learning.train import DEFAULT_SIGMA

    _, truth, _ = synthesize([], 21, noise=0.0, steps=150)
    chans = [c for c in DEFAULT_SIGMA if c in truth]
    rec, spikes = corrupt(truth, chans, DEFAULT_SIGMA, 22, rho=0.6, spike_fraction=0.01)
    white = diagnose([rec], [], noise_model="white", robust="none")
    assert white["mismatch_detected"]  # what the white-noise pipeline does with it
    rep = diagnose([rec], [], noise_model="auto")
    assert not rep["mismatch_detected"] and rep["explanation"] == []
    ch = rep["noise"]["channels"]
    assert set(ch) == set(chans)
    # lag-1 correlation of each channel within 4 standard errors (√((1 − ρ²)/n)) of 0.6, minus the
    # shrinkage of re-estimated initial states
    assert all(v["order"] >= 1 and abs(v["lag1_correlation"] - 0.6) < 4 * np.sqrt(0.64 / 151) + 0.05
               for v in ch.values())
    found = {(o["channel"], o["row"]) for o in rep["noise"]["outliers"]}
    assert found <= set(spikes) and len(found) >= len(spikes) - 1
    assert all(15 < abs(o["size_sigma"]) < 25 for o in rep["noise"]["outliers"])
    with pytest.raises(ValueError, match="noise_model"):
        diagnose([rec], [], noise_model="pink")
    with pytest.raises(ValueError, match="robust"):
        diagnose([rec], [], robust="tukey")


def test_scaled_chi2_tail_is_the_mixture_of_chi2_over_a_lognormal_scale():
    """chi2.scaled_sf / scaled_ppf: P(S X > x), X ~ χ²_p, ln S ~ N(μ, v), against 10⁶ Monte Carlo draws
    (binomial sd of a 10⁻³ tail: 3·10⁻⁵); v = 0 is the χ² (shifted by e^μ)."""
    from semidae.core.diagnose import chi2

    rng = np.random.default_rng(8)
    for p, mu, v in [(1, 0.0, 0.5), (3, 0.2, 0.1)]:
        x = rng.chisquare(p, 1_000_000) * np.exp(rng.normal(mu, np.sqrt(v), 1_000_000))
        thr = chi2.scaled_ppf(1 - 1e-3, p, v, mu)
        assert abs(np.mean(x > thr) - 1e-3) < 5 * np.sqrt(1e-3 / 1e6)
        assert chi2.scaled_sf(thr, p, v, mu) == pytest.approx(1e-3, rel=1e-6)
        assert thr > chi2.ppf(1 - 1e-3, p) * np.exp(mu)  # a random scale fattens the tail
    assert chi2.scaled_ppf(0.999, 2, 0.0, 0.3) == pytest.approx(stats.chi2.ppf(0.999, 2) * np.exp(0.3), rel=1e-12)


def test_score_on_a_slow_column_holds_its_level_with_an_estimated_ar_model():
    """The mechanism of the ρ = 0.9 false alarms: a sensor bias (a constant column) scored on
    residuals whitened by an *estimated* AR(1) model. Its gain is χ²₁ × ((1 − φ̂)/(1 − φ))², and on
    151 samples φ̂ scatters by ≈ 0.05 around 0.9, so the gain's tail is far heavier than χ²₁: the
    plain χ²₁ quantile at 1 % is passed about 4× too often here (measured 0.04–0.05). With the scale's
    log-moments from :meth:`Prewhitener.gain_scale_log_moments` the quantile of the scaled χ² must hold
    the 1 % level: ≤ 12 of 400 series (binomial 99.5 % bound of 400 at 1 %: 10; the estimate of the
    scale's spread from 32 draws adds its own scatter). A high-frequency column (±1 alternating,
    where |A(e^{iω})| barely moves with φ) has a much smaller scale variance than the constant."""
    from semidae.core.diagnose import chi2

    m, rho, reps = 151, 0.9, 400
    rows, n_rows, sig = [(0, "H_m")], [m], {"H_m": 1.0}
    const, alt = np.ones(m), (-1.0) ** np.arange(m)
    plain = scaled = 0
    v_const, v_alt = [], []
    for seed in range(reps):
        x = _ar1(m, rho, 5000 + seed)
        models = noise.noise_models(x, rows, n_rows, [0.2], sig, "auto")
        pw = noise.Prewhitener(rows, n_rows, models, mode="auto")
        w, e = pw(const[:, None])[:, 0], pw(x - x.mean() * 0)
        g = float((w @ e) ** 2 / (w @ w))
        mu, v = pw.gain_scale_log_moments(const)
        plain += g > chi2.ppf(0.99, 1)
        scaled += g > chi2.scaled_ppf(0.99, 1, v, mu)
        v_const.append(v)
        v_alt.append(pw.gain_scale_log_moments(alt)[1])
    assert plain > 2.5 * 0.01 * reps, plain  # the mechanism: the χ² reference is too light
    assert scaled <= 12, scaled
    assert np.median(v_alt) < 0.2 * np.median(v_const)
    pw_white = noise.Prewhitener(rows, n_rows, noise.noise_models(x, rows, n_rows, [0.2], sig, "white"), mode="white")
    assert pw_white.gain_scale_log_moments(const) == (0.0, 0.0)
