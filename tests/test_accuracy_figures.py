"""The accuracy figures and the registration strategies: closed forms, Monte Carlo, cell files."""

from __future__ import annotations

import math

import numpy as np
import pytest
from cells import simple_cell
from lrplan.accuracy.quantile import coverage_of_radius, k2_worst, radius95
from lrplan.accuracy.uncertainty import Chain, build_chain, linearised, monte_carlo, registrations
from lrplan.errors import CellError
from lrplan.model.cell import validate_cell
from lrplan.model.instrument import (
    Instrument,
    Registration,
    pattern_normals,
    pattern_tensors_of,
    registration_from_mapping,
    sphere_pattern_tensors,
)
from lrplan.model.kinematics import grid
from lrplan.visibility.engine import compute_visibility

# ----------------------------------------------------------------------------- the 95 % radius


def test_erf_is_scipys_to_the_last_bit() -> None:
    """quantile.erf (numpy, no scipy import) against scipy.special.erf: equal to one ulp
    everywhere (bit for bit where numpy's exp is the C library's, as here on x86-64 Linux),
    odd, exact at its ends; and against math.erf (the C library's, within 2 ulps)."""
    from lrplan.accuracy.quantile import erf
    from scipy.special import erf as scipy_erf

    rng = np.random.default_rng(3)
    x = np.concatenate([rng.uniform(-1, 1, 200_000), rng.uniform(-9, 9, 200_000),
                        np.sqrt(0.5 * rng.uniform(3.8, 400, 200_000)),   # what the χ²₃ cdf asks
                        [0.0, -0.0, 1.0, -1.0, np.nextafter(1.0, 2), 8.0, np.nextafter(8.0, 0), 30.0,
                         1e-300, 5e-324, np.inf, -np.inf]])
    ours, theirs = erf(x), scipy_erf(x)
    np.testing.assert_array_max_ulp(ours, theirs, maxulp=1)
    assert np.mean(ours == theirs) > 0.999
    assert np.array_equal(np.signbit(ours), np.signbit(x)) and np.isnan(erf(np.array([np.nan]))).all()
    assert np.array_equal(erf(-x), -ours)
    assert ours[-2:].tolist() == [1.0, -1.0] and erf(np.array([6.0]))[0] == 1.0
    np.testing.assert_array_max_ulp(ours[::97], np.array([math.erf(v) for v in x[::97]]), maxulp=2)


def test_the_packaged_table_is_the_computed_one(tmp_path) -> None:  # type: ignore[no-untyped-def]
    """data/r95_table.npy is what compute_table gives (written by ``python -m
    lrplan.accuracy.quantile --write-table``); a missing or damaged file is computed instead."""
    from lrplan.accuracy import quantile

    packaged = np.load(quantile.TABLE_FILE, allow_pickle=False)
    np.testing.assert_allclose(packaged, quantile.compute_table(), rtol=1e-13, atol=0)
    assert packaged.shape == (quantile.TABLE_N, quantile.TABLE_N) and quantile._table() is not None
    quantile._table.cache_clear()
    try:
        bad = tmp_path / "r95_table.npy"
        bad.write_bytes(b"not a table")
        quantile.TABLE_FILE, kept = bad, quantile.TABLE_FILE
        np.testing.assert_array_equal(quantile._table(), quantile.compute_table())
    finally:
        quantile.TABLE_FILE = kept
        quantile._table.cache_clear()



@pytest.mark.parametrize(("lam", "want"), [((1.0, 0.0, 0.0), 1.959963984540054),    # √χ²₁(0.95)
                                           ((1.0, 1.0, 0.0), 2.447746830680816),    # √χ²₂(0.95)
                                           ((1.0, 1.0, 1.0), 2.795483482915108)])   # √χ²₃(0.95)
def test_radius_matches_the_chi_square_closed_forms(lam: tuple[float, ...], want: float) -> None:
    cov = np.diag(lam) * 4.0  # σ = 2 on the non-zero axes
    assert float(radius95(cov)) == pytest.approx(2.0 * want, rel=1e-8)
    assert float(radius95(cov, exact=False)) == pytest.approx(2.0 * want, rel=5e-5)


def test_radius_of_anisotropic_errors_agrees_with_monte_carlo() -> None:
    rng = np.random.default_rng(7)
    for _ in range(6):
        q, _ = np.linalg.qr(rng.standard_normal((3, 3)))
        lam = np.sort(rng.uniform(0.0, 1.0, 3) ** 3)[::-1] + 1e-6
        cov = q @ np.diag(lam) @ q.T
        r = float(radius95(cov))
        e = rng.standard_normal((400_000, 3)) @ (q * np.sqrt(lam)).T
        # the sample quantile's standard error is ~0.1 % at 400 000 samples
        assert np.quantile(np.linalg.norm(e, axis=1), 0.95) == pytest.approx(r, rel=0.006)
        assert float(coverage_of_radius(cov[None], np.array([r]))[0]) == pytest.approx(0.95, abs=1e-9)
        k2 = float(k2_worst(cov))
        assert 0.98 * k2 <= r <= 1.3978 * k2  # between the 1-D and the isotropic 3-D case


def test_radius_is_vectorised_and_keeps_nan() -> None:
    cov = np.stack([np.eye(3), np.full((3, 3), np.nan), np.zeros((3, 3))])
    r = radius95(cov)
    assert r[0] == pytest.approx(2.795483482915108) and math.isnan(r[1]) and r[2] == 0.0


# ----------------------------------------------------------------------------- sphere scan patterns

def _simulated_centre_cov(pattern: str, n: int, cap: float, var: tuple[float, float, float],
                          scans: int, seed: int) -> np.ndarray:
    """Per-scan non-linear known-radius sphere fits of simulated points (beam frame): their covariance."""
    rng = np.random.default_rng(seed)
    u = pattern_normals(pattern, n, cap, draws=scans, seed=seed + 1) if pattern == "random" else \
        np.broadcast_to(pattern_normals(pattern, n, cap), (scans, n, 3))
    radius = 25.0
    mu = u[..., 0]
    noise = rng.standard_normal((scans, n, 3)) * np.sqrt(np.array(var))
    noise[..., 0] /= mu  # the range term grows as 1/cos φ (incidence exponent 1)
    pts = radius * u + noise
    c = np.zeros((scans, 3))
    for _ in range(5):  # Gauss–Newton on |x − c| = R
        d = pts - c[:, None]
        dist = np.linalg.norm(d, axis=-1)
        g = d / dist[..., None]
        res = dist - radius
        step = np.linalg.solve(np.einsum("sni,snj->sij", g, g), np.einsum("sni,sn->si", g, res)[..., None])
        c += step[..., 0]
    return np.cov(c.T)


@pytest.mark.parametrize(("pattern", "n", "cap"),
                         [("spiral", 25, 45.0), ("random", 25, 45.0), ("random", 9, 20.0)])
def test_sphere_pattern_model_matches_per_scan_fits(pattern: str, n: int, cap: float) -> None:
    var = (1e-4, 4e-4, 2.5e-4)  # range (normal incidence), azimuth, elevation variances (mm²)
    t = sphere_pattern_tensors(Instrument(sphere_pattern=pattern, points_per_sphere=n, sphere_cap_deg=cap))
    model = var[0] * t[0] + var[1] * t[1] + var[2] * t[2]
    sim = _simulated_centre_cov(pattern, n, cap, var, 20_000, 3)
    assert np.allclose(np.diag(sim), np.diag(model), rtol=0.06), (np.diag(sim), np.diag(model))


def test_random_patterns_are_worse_than_their_even_limit() -> None:
    even = sphere_pattern_tensors(Instrument(sphere_pattern="even", points_per_sphere=9, sphere_cap_deg=20.0))
    rand = sphere_pattern_tensors(Instrument(sphere_pattern="random", points_per_sphere=9,
                                             sphere_cap_deg=20.0))
    assert np.all(np.diag(rand[0]) > np.diag(even[0]))  # Jensen: E[M⁻¹KM⁻¹] ≥ the even limit
    # one pattern's tensors are its own fit geometry exactly
    u = pattern_normals("spiral", 12, 30.0)
    m_inv = np.linalg.inv(u[0].T @ u[0])
    assert np.allclose(pattern_tensors_of(u, 1.0)[1], m_inv @ (u[0].T * u[0, :, 1] ** 2) @ u[0] @ m_inv)


# ----------------------------------------------------------------------------- strategies

def _triangle_chain(strategy: str, calibration_mm: float | None, sigma: float = 0.01) -> Chain:
    a = np.radians([0.0, 120.0, 240.0])
    centres = np.c_[500 * np.cos(a), 500 * np.sin(a), np.zeros(3)]
    centres = np.r_[centres, [[0.0, 0.0, 400.0]]]
    stations = [[0, 1, 2, 3], [0, 1, 2, 3], [0, 1, 2, 3]]
    cal = np.full(4, np.inf if calibration_mm is None else calibration_mm)
    return Chain(centres=centres, points=np.array([[100.0, 50.0, 20.0]]), normals=np.array([[0.0, 0.0, 1.0]]),
                 owner=np.zeros(1, dtype=np.int64), spheres=[np.array(s) for s in stations],
                 sphere_cov=[np.repeat((sigma**2 * np.eye(3))[None], 4, axis=0) for _ in stations],
                 station_points=[np.array([0]) if t == 2 else np.zeros(0, dtype=np.int64) for t in range(3)],
                 point_cov=[np.zeros((1 if t == 2 else 0, 3, 3)) for t in range(3)],
                 feature_station=np.array([2]), depth=np.array([0, 1, 1]), strategy=strategy,
                 calibration_mm=cal)


def test_nominal_with_exact_spheres_is_the_single_fit_and_calibration_adds() -> None:
    exact = linearised(_triangle_chain("nominal", 0.0))
    one = linearised(_triangle_chain("chain", None))  # station 1 of a chain: the same fit onto the nominals
    assert np.allclose(exact.transform_cov[2], one.transform_cov[0], rtol=1e-6)
    loose = linearised(_triangle_chain("nominal", 0.01))
    # calibration σ equal to the readings' σ: every fit's variance doubles (independent, same weights)
    assert np.allclose(loose.transform_cov[2], 2 * exact.transform_cov[2], rtol=1e-6)


def test_network_of_identical_stations_averages_them() -> None:
    # three stations seeing the same four free spheres: the network's sphere estimates average
    # the three readings; each station's transform still carries its own readings' noise
    net = linearised(_triangle_chain("network", None))
    chain = linearised(_triangle_chain("chain", None))
    assert np.all(net.registration_u95_mm <= chain.registration_u95_mm * (1 + 1e-9))
    assert net.registration_u95_mm[2] < chain.registration_u95_mm[2]


@pytest.mark.parametrize(("strategy", "cal"), [("chain", 0.004), ("nominal", 0.004), ("network", None),
                                               ("network", 0.004)])
def test_strategies_monte_carlo_agrees_with_linearised(strategy: str, cal: float | None) -> None:
    cell = validate_cell(simple_cell())
    conf = grid(cell)
    vis = compute_visibility(cell, conf)
    order = np.array([0, 3, 6, 9], dtype=np.int64)
    fs = np.argmax(vis.coverage[order], axis=0)
    cell.registration = Registration(strategy, None if cal is None else cal * 1e3)
    chain = build_chain(cell, Instrument(), conf.z_mm[order], conf.theta_deg[order],
                        [np.flatnonzero(vis.spheres[c]) for c in order], fs)
    lin, mc = linearised(chain), monte_carlo(chain, samples=3000, seed=2)
    assert np.max(np.abs(mc.registration_u95_mm / lin.registration_u95_mm - 1)) < 0.05
    assert np.max(np.abs(mc.feature_u95_mm / lin.feature_u95_mm - 1)) < 0.05
    assert np.all(lin.feature_u95_mm >= lin.feature_u_k2_worst_mm * 0.98)


def test_batched_registrations_equal_one_by_one() -> None:
    rng = np.random.default_rng(0)
    centres = rng.uniform(-600, 600, (5, 3))
    spheres = np.array([[[0, 1, 2, 3], [1, 2, 3, 4], [0, 2, 4, -1]],
                        [[4, 3, 2, -1], [0, 1, 2, 3], [0, 1, 4, 3]]])
    cov = np.where((spheres >= 0)[..., None, None], 1e-4 * np.eye(3), 0.0)
    for strategy in ("chain", "network", "nominal"):
        cal = np.full(5, 0.005)
        both = registrations(centres, spheres, cov, strategy, cal)
        for b in range(2):
            one = registrations(centres, spheres[b:b + 1], cov[b:b + 1], strategy, cal)
            assert np.allclose(both.cov6[b], one.cov6[0], rtol=1e-9, atol=1e-18), strategy


def test_registration_settings_are_checked_and_round_trip(tmp_path) -> None:  # type: ignore[no-untyped-def]
    from lrplan.importers.yaml_cell import read_cell, write_cell

    names = ["S1", "S2", "S3"]
    reg = registration_from_mapping({"strategy": "network", "sphere_calibration_um": 4,
                                     "spheres": {"S2": 2}}, names)
    assert list(reg.calibration_mm(names)) == [0.004, 0.002, 0.004]
    with pytest.raises(CellError, match="strategy"):
        registration_from_mapping({"strategy": "bundle"}, names)
    with pytest.raises(CellError, match="no calibration"):
        registration_from_mapping({"strategy": "nominal", "spheres": {"S1": 3}}, names)
    with pytest.raises(CellError, match="'S9'"):
        registration_from_mapping({"spheres": {"S9": 3}}, names)
    cell = validate_cell(simple_cell())
    cell.registration = Registration("nominal", 5.0, {cell.sphere_names[0]: 2.0})
    cell.instrument = Instrument(transverse_mpe_um=20.0, mpe_rule="normal_k2", sphere_pattern="random")
    back = read_cell(write_cell(cell, tmp_path))
    assert back.registration == cell.registration and back.instrument == cell.instrument


def test_usd_cell_carries_the_accuracy_settings() -> None:
    from lrplan.exporters.usdcell import cell_stage
    from lrplan.importers.usd import read_cell

    cell = validate_cell(simple_cell())
    cell.registration = Registration("network", 3.0)
    cell.instrument = Instrument(distance_mpe_um=12.0, range_um_per_m=1.0, sphere_pattern="even")
    back = read_cell(cell_stage(cell))
    assert back.registration == cell.registration and back.instrument == cell.instrument
