"""Star recognition (paper Section III-C and ours) and the navigation offset."""

from __future__ import annotations

import numpy as np
import pytest
from astropy import units as u
from astropy.coordinates import SkyCoord
from scipy.stats import binom

from giirs import instrument, projection
from giirs.catalog.loaders import GuideCatalog
from giirs.field import catalog_distance_deg, image_distance_deg, predict_field
from giirs.navigation import navigation_offset, predicted_position
from giirs.recognition import METHODS, Recognition, RecognitionConfig, recognise
from giirs.reproduce import table5

DATE = "2021-03-15T04:00:00"
PAPER = RecognitionConfig(method="paper")
#: Sirius: a real Hipparcos star, 17 deg from the fields of these tests.
SIRIUS = 32349


def test_eq10_eq11():
    rng = np.random.default_rng(0)
    ra1, dec1 = rng.uniform(0, 360, 200), rng.uniform(-12, 12, 200)
    ra2, dec2 = ra1 + rng.normal(0, 0.5, 200), dec1 + rng.normal(0, 0.5, 200)
    ref = SkyCoord(ra1 * u.deg, dec1 * u.deg).separation(SkyCoord(ra2 * u.deg, dec2 * u.deg))
    # Eq. 11's arccos loses precision at small angles: ~1e-8 rad at 0.5 deg, far below 1e-7 deg.
    assert np.allclose(catalog_distance_deg(ra1, dec1, ra2, dec2), ref.deg, atol=1e-7)
    # Eq. 10: psi times the pixel distance; sqrt(2) px is the paper's threshold, which it
    # prints to five decimals (0.00454 deg).
    assert image_distance_deg(0, 0, 1, 1) == pytest.approx(0.00454, abs=5e-6)
    assert RecognitionConfig().match_tol_px == pytest.approx(np.sqrt(2), rel=5e-6 / 0.00454)


@pytest.fixture(scope="module")
def cases_by_n():
    cases, _ = table5.make_cases(min_stars=1, max_stars=9)
    rng = np.random.default_rng(1)
    out = {}
    for n in range(1, 10):
        group = [c for c in cases if len(c.stars) == n]
        out[n] = [group[i] for i in rng.choice(len(group), min(4, len(group)), replace=False)]
    return out


@pytest.mark.parametrize("n", range(1, 10))
def test_prior_method_identifies_fields_with_1_to_9_stars(cases_by_n, n):
    df = table5.position_level(cases_by_n[n], seed=n, pointing_px=8.0)
    assert len(df) > 0
    assert df.prior_ok.all(), df
    assert not df.prior_wrong.any()


def test_paper_method_does_as_well_as_the_paper_reports(cases_by_n):
    cases = cases_by_n[3] + cases_by_n[5] + cases_by_n[2]
    df = table5.position_level(cases, seed=7, pointing_px=3.0)
    # The paper reports >= 93.75 % success for every star number; the failures a method that
    # good shows on these cases stay within this count with 99 % probability.
    allowed = binom.ppf(0.99, len(df), 1.0 - 0.9375)
    assert (~df.paper_ok).sum() <= allowed, df


def _toy_catalog(pixels, mags, los=(100.0, 0.0)):
    """A catalogue whose stars sit (before apparent-place shifts) at the given pixels."""
    px, py = np.array(pixels, float).T
    ra, dec = projection.pixel_to_radec(px, py, *los)
    return GuideCatalog.from_columns({"ra": ra, "dec": dec, "v": np.array(mags, float),
                                      "hip": np.arange(1, len(mags) + 1)})


def test_refuses_ambiguous_single_star_without_target():
    cat = _toy_catalog([(128, 165), (138, 165)], [5.0, 5.0])
    field = predict_field(100.0, 0.0, DATE, 0.0, catalog=cat, margin_px=30)
    k = field.index_of(1)
    x, y = np.array([field.x[k] + 3.0]), np.array([field.y[k]])
    flux = instrument.star_energy(np.array([5.0]))
    rec = recognise(x, y, flux, los_ra=100.0, los_dec=0.0, date_obs=DATE, t_ref=0.0,
                    target_hip=None, catalog=cat)
    assert rec.status == "not_recognised" and "ambiguous" in rec.reason
    assert rec.target is None and rec.identifications == ()
    # With TARGHIP the paper's rule applies (one star = the predicted one), checked by the prior.
    rec = recognise(x, y, flux, los_ra=100.0, los_dec=0.0, date_obs=DATE, t_ref=0.0,
                    target_hip=1, catalog=cat)
    assert rec.ok and rec.target == 0 and rec.identifications[0].hip == 1
    assert "paper rule" in rec.reason


def test_refuses_far_and_inconsistent_single_star():
    cat = _toy_catalog([(128, 165)], [3.0])
    rec = recognise(np.array([200.0]), np.array([40.0]), instrument.star_energy(np.array([7.0])),
                    los_ra=100.0, los_dec=0.0, date_obs=DATE, t_ref=0.0, target_hip=1,
                    catalog=cat)
    assert rec.status == "not_recognised" and rec.reason


def test_two_stars_resolved_by_separation_vector():
    # Two catalogue pairs with the same separation, one along x and one along y: the distance
    # alone (paper) cannot tell them apart, the separation vector (ours) can.
    cat = _toy_catalog([(60, 100), (110, 100), (180, 200), (180, 250)], [5.0, 5.5, 5.0, 5.5])
    field = predict_field(100.0, 0.0, DATE, 0.0, catalog=cat, margin_px=30)
    order = [field.index_of(h) for h in (3, 4)]
    x, y = field.x[order] + 4.0, field.y[order] - 3.0
    flux = instrument.star_energy(field.magnitude[order])
    rec = recognise(x, y, flux, los_ra=100.0, los_dec=0.0, date_obs=DATE, t_ref=0.0,
                    target_hip=3, catalog=cat)
    assert rec.ok and rec.target == 0
    assert [i.hip for i in rec.identifications] == [3, 4]
    assert rec.confidence >= RecognitionConfig().min_confidence  # not a refusal
    assert isinstance(rec, Recognition) and rec.catalog_ids(2) == ["HIP 3", "HIP 4"]


def test_no_stars_and_config_validation():
    rec = recognise(np.array([]), np.array([]), np.array([]), los_ra=100.0, los_dec=0.0,
                    date_obs=DATE, t_ref=0.0, target_hip=None)
    assert rec.status == "not_recognised"
    with pytest.raises(ValueError):
        RecognitionConfig(method="magic")


def test_navigation_offset_and_prediction():
    nav = navigation_offset(130.5, 160.0, 128.0, 161.0)
    assert set(nav) == {"measured_x", "measured_y", "predicted_x", "predicted_y", "dx_px",
                        "dy_px", "dx_urad", "dy_urad"}
    assert nav["dx_px"] == 2.5 and nav["dy_urad"] == pytest.approx(-56.0)
    cat = _toy_catalog([(100, 150)], [4.0])
    at = {t: predicted_position(1, los_ra=100.0, los_dec=0.0, date_obs=DATE, t_ref=t,
                                catalog=cat) for t in (0.0, 2.0)}
    # The line of sight turns at the sidereal rate: in 2 s the star drifts by V_x * 2 along +x
    # (Eq. 2) and stays in y; 1e-3 px covers the projection's curvature over 2.6 px.
    assert at[2.0][0] - at[0.0][0] == pytest.approx(2 * instrument.drift_velocity(0.0), abs=1e-3)
    assert at[2.0][1] == pytest.approx(at[0.0][1], abs=1e-3)
    # The apparent place moves the catalogue position by aberration: at most 20.9" annual (at
    # perihelion) plus 2.2" orbital, 2 px at 11.55" per pixel; this catalogue has no proper
    # motion.
    assert np.hypot(at[0.0][0] - 100, at[0.0][1] - 150) < (20.9 + 2.2) / 11.55
    with pytest.raises(KeyError):
        predicted_position(SIRIUS, los_ra=100.0, los_dec=0.0, date_obs=DATE, t_ref=0.0)


def test_paper_single_star_is_the_predicted_star_at_its_predicted_place():
    cat = _toy_catalog([(128, 165), (60, 40)], [5.0, 6.0])
    field = predict_field(100.0, 0.0, DATE, 4.0, catalog=cat, margin_px=30)
    k = field.index_of(1)
    x, y = np.array([field.x[k] + 3.0]), np.array([field.y[k] - 2.0])
    rec = recognise(x, y, None, los_ra=100.0, los_dec=0.0, date_obs=DATE, t_ref=4.0,
                    target_hip=1, catalog=cat, config=PAPER)
    assert rec.ok and rec.target == 0 and rec.reason == "single star taken as the predicted one"
    ident = rec.identifications[0]
    assert (ident.hip, ident.catalog_id, ident.magnitude) == (1, "HIP 1", 5.0)
    # The navigation offset is measured against this: the prediction of the field itself.
    assert (ident.predicted_x, ident.predicted_y) == (field.x[k], field.y[k])


@pytest.mark.parametrize("method", METHODS)
def test_single_star_with_targhip_outside_the_field_is_not_recognised(method):
    rec = recognise(np.array([128.0]), np.array([165.0]), instrument.star_energy(np.array([5.0])),
                    los_ra=100.0, los_dec=0.0, date_obs=DATE, t_ref=0.0, target_hip=SIRIUS,
                    config=RecognitionConfig(method=method))
    assert rec.status == "not_recognised" and rec.reason
    assert rec.target is None and rec.identifications == ()
    if method == "paper":
        assert f"HIP {SIRIUS}" in rec.reason


def test_paper_single_star_without_a_position_is_not_recognised():
    cat = _toy_catalog([(128, 165)], [5.0])
    rec = recognise(np.array([np.nan]), np.array([165.0]), None, los_ra=100.0, los_dec=0.0,
                    date_obs=DATE, t_ref=0.0, target_hip=1, catalog=cat, config=PAPER)
    assert rec.status == "not_recognised" and "finite position" in rec.reason
    assert rec.identifications == ()


@pytest.mark.parametrize("method", METHODS)
def test_every_identification_is_finite(method):
    # One, two and three stars (the three branches of the paper's method): an identification
    # always carries a finite predicted position.
    cat = _toy_catalog([(128, 165), (150, 200), (90, 120)], [5.0, 5.5, 6.0])
    field = predict_field(100.0, 0.0, DATE, 0.0, catalog=cat, margin_px=30)
    for n in (1, 2, 3):
        x, y = field.x[:n] + 2.0, field.y[:n] - 1.0
        rec = recognise(x, y, instrument.star_energy(field.magnitude[:n]), los_ra=100.0,
                        los_dec=0.0, date_obs=DATE, t_ref=0.0, target_hip=int(field.hip[0]),
                        catalog=cat, config=RecognitionConfig(method=method))
        assert rec.ok, (n, rec.reason)
        assert rec.target == 0
        for ident in rec.identifications:
            assert np.isfinite([ident.predicted_x, ident.predicted_y, ident.magnitude]).all()


def test_one_detection_shortcut_finds_what_the_matching_finds():
    # The one-detection path of hypotheses against the general one-to-one matching, on real
    # predicted fields (to V 7.5, more candidates than the default's) and detections near them.
    from giirs.field import merge_double_candidates
    from giirs.recognition import prior

    cfg = RecognitionConfig(mag_limit=7.5)
    rng = np.random.default_rng(3)
    compared = 0
    for ra in rng.uniform(0.0, 360.0, 12):
        field = merge_double_candidates(
            predict_field(float(ra), float(rng.uniform(-8, 8)), DATE, 4.0,
                          mag_limit=cfg.mag_limit, margin_px=cfg.candidate_margin_px),
            cfg.double_star_px)
        # detections within the pointing-error range of a candidate
        for _ in range(5 if len(field) else 0):
            k = rng.integers(len(field))
            x = np.array([field.x[k] + rng.uniform(-15, 15)])
            y = np.array([field.y[k] + rng.uniform(-15, 15)])
            m = np.array([rng.uniform(3, 8)])
            ox, oy = x[:, None] - field.x[None, :], y[:, None] - field.y[None, :]
            ok = np.hypot(ox, oy) <= cfg.max_pointing_error_px + cfg.match_tol_px
            fast = prior.hypotheses(x, y, m, field, cfg)
            assert fast == prior._matched(x, y, m, field, cfg, ox, oy, ok)
            compared += len(fast)
    assert compared >= 20  # interpretations compared, not only empty lists
