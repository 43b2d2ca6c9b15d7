"""PipelineConfig to and from plain dicts (the form a batch hands to its worker processes)."""

from __future__ import annotations

import dataclasses
import json

import pytest

from giirs.detection import DetectionConfig
from giirs.fit import PsfFitConfig
from giirs.pipeline import PipelineConfig
from giirs.recognition import RecognitionConfig

CHANGED = PipelineConfig(
    noise_mask="eq1", alpha=2.5, saturation=None,
    detection=dataclasses.replace(DetectionConfig(), accept_sigma=7.5, max_candidates=11),
    psf=PsfFitConfig(exposure=0.2, fit_background=False, half_width=3),
    recognition=RecognitionConfig(method="paper", match_tol_deg=0.01, use_magnitudes=False),
)


@pytest.mark.parametrize("config", [PipelineConfig(), PipelineConfig.paper(), CHANGED],
                         ids=["default", "paper", "changed"])
def test_from_dict_inverts_to_dict(config):
    back = PipelineConfig.from_dict(config.to_dict())
    assert back == config
    assert type(back.detection) is DetectionConfig and type(back.psf) is PsfFitConfig
    assert back.recognition is None or type(back.recognition) is RecognitionConfig
    assert PipelineConfig.from_dict(json.loads(config.to_json())) == config


def test_changed_nested_fields_survive_and_differ_from_the_default():
    back = PipelineConfig.from_dict(CHANGED.to_dict())
    assert back.detection.accept_sigma == 7.5 and back.psf.fit_background is False
    assert back.recognition.match_tol_deg == 0.01
    assert back != PipelineConfig() and back != PipelineConfig.paper()


def test_missing_fields_take_their_defaults():
    assert PipelineConfig.from_dict({}) == PipelineConfig()
    assert PipelineConfig.from_dict({"psf": {"half_width": 3}}).psf == PsfFitConfig(half_width=3)


@pytest.mark.parametrize(("d", "named"), [
    ({"detecter": "stack"}, "unknown PipelineConfig key(s): 'detecter'"),
    ({"psf": {"sigma": 0.3, "zeta": 1}}, "unknown psf key(s): 'sigma', 'zeta'"),
    ({"detection": {"accept": 5}}, "unknown detection key(s): 'accept'"),
    ({"recognition": {"mode": "paper"}}, "unknown recognition key(s): 'mode'"),
])
def test_unknown_keys_are_errors_naming_them(d, named):
    with pytest.raises(ValueError) as exc:
        PipelineConfig.from_dict(d)
    assert str(exc.value) == named


def test_worker_processes_run_the_configuration_they_are_given():
    # process_files hands the configuration to its worker processes as to_dict()
    from pathlib import Path

    from giirs.batch import process_files

    sample = Path(__file__).resolve().parents[1] / "sample_data"
    paths = [sample / "bright_single.fits", sample / "two_stars.fits"]
    paper = PipelineConfig.paper()
    one = process_files(paths, None, paper, workers=1, progress=False)
    two = process_files(paths, None, paper, workers=2, progress=False)
    assert list(two["method"]) == ["lsf", "lsf"]  # the paper's positions, not the PSF fit
    cols = ["sequence", "status", "n_stars", "x0", "y0", "residual_rms"]
    assert one[cols].equals(two[cols])


@pytest.mark.parametrize("size", [14, 0, -3, 15.0, True])
def test_detection_config_wants_an_odd_highpass_box(size):
    # the high-pass box is centred on its pixel (giirs.detection.stack_image.box_mean)
    with pytest.raises(ValueError, match="highpass_px"):
        DetectionConfig(highpass_px=size)
