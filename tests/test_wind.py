"""Wind model: mean profile, Dryden turbulence statistics (MIL-F-8785C low altitude, reference 10.1),
"1 - cos" gusts and reproducibility."""
import math

import numpy as np
import pytest
from scipy.optimize import minimize_scalar

from bridge.wind import FT_PER_M, Gust, Wind, dryden_sigma_and_scale

DT = 1.0 / 400.0


def run(wind, steps, alt_m, airspeed_m_s, dt=DT):
    """Turbulence in wind axes (u downwind, v right of it, w down) as an (N, 3) array."""
    out = np.empty((steps, 3))
    for k in range(steps):
        wind.step(dt, alt_m, airspeed_m_s)
        out[k] = wind.turbulence_uvw_m_s
    return out


def autocorrelation(x, max_lag):
    x = x - x.mean()
    n = len(x)
    spectrum = np.fft.rfft(x, 2 * n)
    acf = np.fft.irfft(spectrum * np.conj(spectrum))[:max_lag + 1]
    return acf / acf[0]


def longitudinal_shape(xi, scale):
    return np.exp(-xi / scale)


def transverse_shape(xi, scale):
    return (1 - xi / (2 * scale)) * np.exp(-xi / scale)


def fitted_scale(acf, lag_m, shape, guess):
    """Scale length that best fits the sampled autocorrelation (least squares over the lags)."""
    result = minimize_scalar(lambda s: np.sum((shape(lag_m, s) - acf) ** 2),
                             bounds=(0.2 * guess, 5 * guess), method="bounded")
    return result.x


def test_intensities_and_scales_match_the_reference_example():
    # Reference 10.1: h = 10 m, light: sigma_w ~ 0.77, sigma_u ~ 1.46 m/s, L_u ~ 67 m, L_w = 10 m.
    sigma_u, sigma_w, scale_u, scale_w = dryden_sigma_and_scale("light", 10.0)
    assert sigma_w == pytest.approx(0.77, abs=0.01)
    assert sigma_u == pytest.approx(1.46, abs=0.02)
    assert scale_u == pytest.approx(67.0, rel=0.02)
    assert scale_w == pytest.approx(10.0)
    # Moderate doubles the sigmas; below 10 ft the altitude is clamped.
    assert dryden_sigma_and_scale("moderate", 10.0)[0] == pytest.approx(2 * sigma_u)
    assert dryden_sigma_and_scale("severe", 0.0) == dryden_sigma_and_scale("severe", 10.0 / FT_PER_M)


@pytest.mark.parametrize("dt", [1.0 / 400.0, 1.0 / 50.0])
def test_dryden_std_and_correlation_lengths_match_specification(dt):
    # 10 ft (clamped) at 40 m/s: L_u = 23 m, L_w = 3 m, so 300 s covers ~500 L_u and ~4000 L_w.
    alt_m, airspeed = 1.0, 40.0
    sigma_u, sigma_w, scale_u, scale_w = dryden_sigma_and_scale("moderate", alt_m)
    seconds = 300.0 if dt < 0.01 else 1200.0
    samples = run(Wind(turbulence="moderate", seed=7), int(seconds / dt), alt_m, airspeed, dt)
    assert samples[:, 0].std() == pytest.approx(sigma_u, rel=0.06)
    assert samples[:, 1].std() == pytest.approx(sigma_u, rel=0.06)
    assert samples[:, 2].std() == pytest.approx(sigma_w, rel=0.04)
    assert abs(np.corrcoef(samples.T)[0, 1]) < 0.05                      # components independent
    for column, scale, shape in ((0, scale_u, longitudinal_shape), (1, scale_u, transverse_shape),
                                 (2, scale_w, transverse_shape)):
        lags = int(3 * scale / (airspeed * dt))
        acf = autocorrelation(samples[:, column], lags)
        lag_m = np.arange(lags + 1) * airspeed * dt
        assert fitted_scale(acf, lag_m, shape, scale) == pytest.approx(scale, rel=0.12)
        # and the shape itself: one scale length away the correlation is e^-1 or e^-1 / 2
        one_scale = int(round(scale / (airspeed * dt)))
        assert acf[one_scale] == pytest.approx(shape(one_scale * airspeed * dt, scale), abs=0.06)


def test_hovering_uses_the_one_metre_per_second_convection_floor():
    # No airspeed, no mean wind: V = 1 m/s, so w decorrelates over L_w / 1 m/s = 3.05 s. One run of
    # 1500 s holds ~500 correlation times: its estimate of the correlation scatters by ~0.045, so
    # four seeds are averaged.
    scale_w = dryden_sigma_and_scale("light", 0.0)[3]
    lag = int(round(scale_w / 0.05))
    acf = np.mean([autocorrelation(run(Wind(turbulence="light", seed=seed), int(1500.0 / 0.05), 0.0, 0.0,
                                       dt=0.05)[:, 2], lag) for seed in (3, 4, 5, 6)], axis=0)
    assert acf[lag] == pytest.approx(transverse_shape(scale_w, scale_w), abs=0.06)
    assert acf[lag] < 0.5                                                # not frozen by V = 0


def test_mean_wind_direction_from_and_log_profile():
    wind = Wind(speed_m_s=5.0, dir_from_deg=270.0)                      # westerly: blows toward east
    wn, we, wd = wind.step(DT, 10.0, 0.0)
    assert (wn, we, wd) == pytest.approx((0.0, 5.0, 0.0), abs=1e-12)
    low = wind.step(DT, 2.0, 0.0)[1]
    high = wind.step(DT, 50.0, 0.0)[1]
    assert 0.0 < low < 5.0 < high
    assert low == pytest.approx(5.0 * math.log(2.0 / 0.03) / math.log(10.0 / 0.03))
    assert wind.step(DT, 0.0, 0.0) == pytest.approx((0.0, 0.0, 0.0), abs=1e-12)   # below z0
    north = Wind(speed_m_s=3.0, dir_from_deg=0.0, profile="uniform")
    assert north.step(DT, 0.5, 0.0) == pytest.approx((-3.0, 0.0, 0.0), abs=1e-12)


def test_turbulence_axes_follow_the_mean_wind():
    # Wind from the north blows south: u (downwind) lies along -N, v (right of downwind) along -E.
    wind = Wind(speed_m_s=8.0, dir_from_deg=0.0, turbulence="light", seed=5, profile="uniform")
    for _ in range(100):
        wn, we, wd = wind.step(DT, 300.0, 8.0)
        u, v, w = wind.turbulence_uvw_m_s
        assert (wn, we, wd) == pytest.approx((-8.0 - u, -v, w), abs=1e-12)


def test_one_minus_cosine_gust_shape():
    gust = Gust(start_s=1.0, duration_s=2.0, peak_ned_m_s=(0.0, 4.0, -1.0))
    wind = Wind(gusts=[gust, {"start_s": 10.0, "duration_s": 1.0, "peak_ned_m_s": (2.0, 0.0, 0.0),
                              "hold_s": 3.0}])
    series = [wind.step(0.01, 10.0, 0.0) for _ in range(1500)]
    at = lambda t: series[int(round(t / 0.01)) - 1]                       # noqa: E731
    assert at(0.9) == (0.0, 0.0, 0.0)
    assert at(2.0) == pytest.approx((0.0, 4.0, -1.0))                   # peak at mid-gust
    assert at(1.5) == pytest.approx((0.0, 2.0, -0.5))                   # half way up the cosine
    assert at(3.1) == pytest.approx((0.0, 0.0, 0.0))
    assert at(12.0)[0] == pytest.approx(2.0)                            # plateau of the held gust
    assert at(13.75)[0] == pytest.approx(1.0)                           # falling half: 13.5-14 s
    assert at(14.1)[0] == 0.0


def test_same_seed_same_sequence_other_seed_differs():
    a = run(Wind(3.0, 45.0, "moderate", seed=11), 2000, 20.0, 5.0)
    b = run(Wind(3.0, 45.0, "moderate", seed=11), 2000, 20.0, 5.0)
    c = run(Wind(3.0, 45.0, "moderate", seed=12), 2000, 20.0, 5.0)
    assert np.array_equal(a, b)
    assert not np.allclose(a, c)


def test_no_turbulence_means_steady_wind_and_bad_level_is_rejected():
    wind = Wind(speed_m_s=4.0, dir_from_deg=90.0, turbulence="none", profile="uniform")
    for alt_m in (1.0, 5.0, 100.0):
        assert wind.step(DT, alt_m, 10.0) == pytest.approx((0.0, -4.0, 0.0), abs=1e-12)
    with pytest.raises(ValueError):
        Wind(turbulence="hurricane")
