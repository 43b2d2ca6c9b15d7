"""The pipeline with TARGHIP: catalogue identification and the navigation offset, end to end."""

import math

import numpy as np
import pytest

from giirs import instrument
from giirs.field import predict_field
from giirs.pipeline import PipelineConfig, process
from giirs.simulate import SkyStar, multi_star_scene

# The paper's nine-star field (Fig. 7 and 14).
LOS_RA, LOS_DEC = 84.063, -5.648
DATE = "2017-04-12T16:00:00.000"
#: The navigation offset is the measured minus the predicted position: the prediction is the
#: simulation's own projection, so the offset is off by the centroid's error alone. Three
#: times the looser method's mean error at sigma_n = 6 (the paper's COM + LSF, eps_o 0.05 px
#: in Table 6).
OFFSET_TOL_PX = 0.15


def _field_scene(error_px=(3.0, -2.0), sigma_n=6.0, seed=0):
    field = predict_field(LOS_RA, LOS_DEC, DATE, 0.0, mag_limit=7.0, margin_px=0.0)
    inside = ((field.x > 10) & (field.x < instrument.N_X - 20) & (field.y > 10)
              & (field.y < instrument.N_Y - 10))
    stars = [SkyStar(float(a), float(d), float(m), catalog_id=f"HIP {h}")
             for a, d, m, h in zip(field.ra[inside], field.dec[inside], field.magnitude[inside],
                                   field.hip[inside], strict=True)]
    assert len(stars) >= 3
    target = int(np.argmin([s.magnitude for s in stars]))
    # The instrument points off by error_px: stars land shifted by that much.
    d_ra = math.degrees(error_px[0] * instrument.PIXEL_ANGLE_RAD) / math.cos(math.radians(LOS_DEC))
    d_dec = math.degrees(error_px[1] * instrument.PIXEL_ANGLE_RAD)  # higher LOS: larger y
    seq, truth = multi_star_scene(stars, los_ra=LOS_RA + d_ra, los_dec=LOS_DEC + d_dec,
                                  sigma_n=sigma_n, seed=seed, date_obs=DATE, target=target,
                                  target_hip=int(stars[target].catalog_id.split()[1]))
    return seq.replace(los_ra=LOS_RA, los_dec=LOS_DEC, target_xy=None), truth, stars, target


@pytest.mark.parametrize("config", [PipelineConfig(), PipelineConfig.paper()],
                         ids=["ours", "paper"])
def test_nine_star_field_is_identified_and_the_offset_measured(config):
    seq, truth, stars, target = _field_scene()
    result = process(seq, config)
    assert result.status == "ok", result.reason
    star = result.stars[result.target]
    assert star.catalog_id == stars[target].catalog_id
    assert star.magnitude == pytest.approx(stars[target].magnitude, abs=1e-6)
    # every detected star is identified, with its true name
    for s in result.stars:
        assert s.catalog_id is not None
        true = min(truth.stars, key=lambda t: np.hypot(t.x[12] - s.fit.at(seq.times[12])[0],
                                                        t.y[12] - s.fit.at(seq.times[12])[1]))
        assert s.catalog_id == true.catalog_id
    nav = result.extra["navigation"]
    assert nav["dx_px"] == pytest.approx(3.0, abs=OFFSET_TOL_PX)
    assert nav["dy_px"] == pytest.approx(-2.0, abs=OFFSET_TOL_PX)
    assert nav["dx_urad"] == pytest.approx(nav["dx_px"] * 56.0)
    record = result.to_dict()
    assert record["stars"][record["target"]]["catalog_id"] == stars[target].catalog_id


def test_unknown_target_is_not_recognised():
    seq, _, _, _ = _field_scene()
    result = process(seq.replace(target_hip=1))  # HIP 1 is far from this field
    assert result.status == "not_recognised"
    assert result.target is None and len(result.stars) >= 3
    assert result.reason


#: Sirius: a real Hipparcos star, 16 deg south of the nine-star field.
SIRIUS = 32349


def _single_star_scene(target_hip=None, error_px=(3.0, -2.0)):
    """The brightest star of the nine-star field alone (the others not rendered), the
    instrument off by ``error_px``, with ``target_hip`` (default: the star's own) as TARGHIP."""
    _, _, stars, target = _field_scene(error_px=error_px)
    star = stars[target]
    if target_hip is None:
        target_hip = int(star.catalog_id.split()[1])
    d_ra = math.degrees(error_px[0] * instrument.PIXEL_ANGLE_RAD) / math.cos(math.radians(LOS_DEC))
    d_dec = math.degrees(error_px[1] * instrument.PIXEL_ANGLE_RAD)
    seq, truth = multi_star_scene([star], los_ra=LOS_RA + d_ra, los_dec=LOS_DEC + d_dec,
                                  sigma_n=6.0, seed=1, date_obs=DATE, target=None,
                                  target_hip=target_hip)
    return seq.replace(los_ra=LOS_RA, los_dec=LOS_DEC), star


def test_paper_single_star_rule_measures_the_offset():
    seq, star = _single_star_scene()
    result = process(seq, PipelineConfig.paper())
    assert len(result.stars) == 1
    assert result.status == "ok", result.reason
    assert result.stars[0].catalog_id == star.catalog_id
    nav = result.extra["navigation"]
    assert nav["dx_px"] == pytest.approx(3.0, abs=OFFSET_TOL_PX)
    assert nav["dy_px"] == pytest.approx(-2.0, abs=OFFSET_TOL_PX)


@pytest.mark.parametrize("config", [PipelineConfig(), PipelineConfig.paper()],
                         ids=["ours", "paper"])
def test_single_star_with_targhip_outside_the_field_is_not_recognised(config):
    seq, _ = _single_star_scene(SIRIUS)
    result = process(seq, config)
    assert len(result.stars) == 1
    assert result.status == "not_recognised" and result.reason
    assert result.target is None
    assert "navigation" not in result.extra
    if config.recognition_config().method == "paper":
        assert f"HIP {SIRIUS}" in result.reason
    record = result.to_dict()
    assert record["status"] == "not_recognised" and record["target"] is None
