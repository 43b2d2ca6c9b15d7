"""A simulated star image for a given attitude (chapter Section 2.3), with its ground truth.

attitude -> stars of the circular field (2.14: the catalogue's cone search, optionally at their
apparent places) -> sensor vectors and projection (2.15-2.17) -> distortion (2.18-2.20) ->
Gaussian positional noise (sigma_x, sigma_y) -> digital image (2.21-2.27).

The truth follows the project's sidecar (``giirs.truth``, one "frame" at t = 0): per star its
catalogue id, magnitude, energy, the position its light was rendered at (after distortion and
positional noise) and the energy that fell on the detector; the noise-free projected positions
are in ``params``. :func:`write_star_image` writes the image as FITS (with a TAN WCS of the
distortion-free model) and the sidecar beside it.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np

from giirs.outputs import atomic_write, safe_name
from giirs.projection import radec_to_unit
from giirs.starsensor.image import (
    STAMP_HALF_WIDTH_SIGMAS,
    ImageConfig,
    digitize,
    render_stars,
    star_energy,
)
from giirs.starsensor.projection import (
    TABLE_2_3,
    Attitude,
    StarSensor,
    distort,
    project,
    sensor_vectors,
)
from giirs.truth import StarTruth, Truth, truth_path_for, write_truth

__all__ = ["StarImage", "field_stars", "simulate_star_image", "fits_header", "write_star_image"]

#: Integer FITS pixels hold counts up to this (BITPIX 16 with BZERO 32768).
UINT16_MAX: int = 65535


@dataclasses.dataclass(frozen=True)
class StarImage:
    """A simulated star image.

    Attributes
    ----------
    image : ndarray, shape ``sensor.shape``
        Counts, indexed ``[X, Y]``.
    truth : Truth
        One frame at t = 0; see the module docstring.
    attitude : Attitude
    sensor : StarSensor
    config : ImageConfig
    """

    image: np.ndarray
    truth: Truth
    attitude: Attitude
    sensor: StarSensor
    config: ImageConfig


def field_stars(
    attitude: Attitude,
    sensor: StarSensor = TABLE_2_3,
    *,
    catalog: Any = None,
    magnitude_limit: float | None = None,
    date_obs: str | None = None,
) -> dict[str, np.ndarray]:
    """Catalogue stars whose spots reach the detector (2.14-2.20).

    The cone search covers the detector's half-diagonal plus the spot stamp and the largest
    distortion at the corners; stars are kept when their distorted position lies within a stamp
    half-width of the detector.

    Parameters
    ----------
    attitude : Attitude
    sensor : StarSensor
    catalog : GuideCatalog, optional
        Default: Hipparcos (``giirs.catalog.default_catalog``).
    magnitude_limit : float, optional
        Faintest V kept (default: the sensor's limiting magnitude).
    date_obs : str, optional
        ISO UTC time: stars at their geocentric apparent place then
        (``giirs.catalog.apparent_radec``); default: catalogue positions.

    Returns
    -------
    dict of ndarray
        ``row`` (catalogue rows), ``catalog_id`` (str), ``ra``, ``dec`` (degrees, as projected),
        ``magnitude``, ``x``, ``y`` (distorted image positions, pixels), in order of brightness.
    """
    from giirs.catalog import apparent_radec, cone_search, default_catalog

    cat = catalog if catalog is not None else default_catalog()
    limit = sensor.limiting_magnitude if magnitude_limit is None else float(magnitude_limit)
    half = int(np.ceil(STAMP_HALF_WIDTH_SIGMAS * sensor.psf_sigma_px)) + 1
    u0, v0 = sensor.principal_point
    corners = np.array([(x, y) for x in (-0.5, sensor.shape[0] - 0.5)
                        for y in (-0.5, sensor.shape[1] - 0.5)])
    dx, dy = sensor.distortion.offsets(corners[:, 0] - u0, corners[:, 1] - v0)
    reach = half + float(np.max(np.hypot(dx, dy)))
    radius = sensor.field_radius_deg + float(np.degrees(reach / sensor.focal_px))
    rows = cone_search(attitude.ra, attitude.dec, radius, cat)
    mag = cat.v[rows]
    rows = rows[np.isfinite(mag) & (mag <= limit)]
    sub = cat.subset(rows)
    if date_obs is not None:
        ra, dec = apparent_radec(sub, date_obs, None)
    else:
        ra, dec = sub.ra, sub.dec
    x, y = distort(*project(sensor_vectors(radec_to_unit(ra, dec), attitude.matrix()), sensor),
                   sensor)
    on = (np.isfinite(x) & (x >= -0.5 - half) & (x < sensor.shape[0] - 0.5 + half)
          & (y >= -0.5 - half) & (y < sensor.shape[1] - 0.5 + half))
    order = np.argsort(sub.v[on], kind="stable")
    idx = np.flatnonzero(on)[order]
    return {
        "row": rows[idx],
        "catalog_id": np.array([cat.catalog_id(int(r)) for r in rows[idx]], dtype=object),
        "ra": np.asarray(ra)[idx],
        "dec": np.asarray(dec)[idx],
        "magnitude": sub.v[idx],
        "x": x[idx],
        "y": y[idx],
    }


def simulate_star_image(
    attitude: Attitude,
    sensor: StarSensor = TABLE_2_3,
    config: ImageConfig | None = None,
    *,
    positional_sigma: tuple[float, float] = (0.0, 0.0),
    catalog: Any = None,
    magnitude_limit: float | None = None,
    date_obs: str | None = None,
    seed: int = 0,
    name: str | None = None,
) -> StarImage:
    """Simulate the star image of a star sensor at ``attitude`` (Section 2.3).

    Parameters
    ----------
    attitude : Attitude
    sensor : StarSensor
        Default: Table 2.3's.
    config : ImageConfig, optional
        Zero point, background, noise, saturation, fill factor (default: the chapter's scale,
        noise-free).
    positional_sigma : (float, float)
        sigma_x, sigma_y of the Gaussian positional noise added to each star's image position,
        pixels (Section 2.3.1, "to simulate centroid error").
    catalog, magnitude_limit, date_obs
        As :func:`field_stars`.
    seed : int
        Seed of the positional and white noise.
    name : str, optional
        Sequence id of the truth (default from the attitude).

    Returns
    -------
    StarImage
    """
    config = config or ImageConfig()
    rng = np.random.default_rng(seed)
    stars = field_stars(attitude, sensor, catalog=catalog, magnitude_limit=magnitude_limit,
                        date_obs=date_obs)
    n = stars["x"].size
    jitter = rng.normal(0.0, 1.0, size=(n, 2)) * np.asarray(positional_sigma, float)
    x, y = stars["x"] + jitter[:, 0], stars["y"] + jitter[:, 1]
    energy = star_energy(stars["magnitude"], config.zero_point)
    signal, recorded = render_stars(sensor.shape, x, y, energy, sensor.psf_sigma_px, config)
    image = digitize(signal, config, rng)
    name = name or f"starsensor_ra{attitude.ra:.4f}_dec{attitude.dec:+.4f}_roll{attitude.roll:.4f}"
    truth = Truth(
        sequence=name,
        times=(0.0,),
        stars=tuple(
            StarTruth(id=f"S{k + 1}", magnitude=float(stars["magnitude"][k]),
                      energy=float(energy[k]), x=(float(x[k]),), y=(float(y[k]),),
                      flux=(float(recorded[k]),), ra=float(stars["ra"][k]),
                      dec=float(stars["dec"][k]), catalog_id=str(stars["catalog_id"][k]))
            for k in range(n)),
        params={
            "simulator": "giirs.starsensor",
            "attitude_deg": dataclasses.asdict(attitude),
            "sensor": _jsonable_sensor(sensor),
            "image": dataclasses.asdict(config),
            "positional_sigma_px": list(map(float, positional_sigma)),
            "projected_x": stars["x"].tolist(),
            "projected_y": stars["y"].tolist(),
            "date_obs": date_obs,
            "seed": int(seed),
        },
    )
    return StarImage(image, truth, attitude, sensor, config)


def _jsonable_sensor(sensor: StarSensor) -> dict[str, Any]:
    out = dataclasses.asdict(sensor)
    out["shape"] = list(sensor.shape)
    out["principal_point"] = list(sensor.principal_point)
    return out


def fits_header(star_image: StarImage) -> dict[str, Any]:
    """FITS keywords of a star image: attitude, sensor, image model and a TAN WCS.

    The WCS is the distortion-free model (2.16-2.17): FITS axis 1 is the array's last index
    (Y), axis 2 its first (X); the CD matrix follows from X - u_0 = f xi', Y - v_0 = -f eta'
    with (xi', eta') the standard coordinates turned by the roll (see
    :mod:`giirs.starsensor.projection`).
    """
    att, sensor, cfg = star_image.attitude, star_image.sensor, star_image.config
    u0, v0 = sensor.principal_point
    c, s = np.cos(np.radians(att.roll)), np.sin(np.radians(att.roll))
    scale = float(np.degrees(1.0 / sensor.focal_px))
    return {
        "SIMULATR": "giirs.starsensor",
        "SENSOR": sensor.name,
        "ATT_RA": att.ra, "ATT_DEC": att.dec, "ATT_ROLL": att.roll,
        "FOCALLEN": sensor.focal_length_mm, "PIXSIZE": sensor.pixel_size_mm,
        "PP_X": u0, "PP_Y": v0, "PSFSIGMA": sensor.psf_sigma_px,
        "DISTORT": not sensor.distortion.is_zero,
        "ZEROPNT": cfg.zero_point, "BKG": cfg.background, "NOISESIG": cfg.noise_sigma,
        "SATURATE": -1.0 if cfg.saturation is None else cfg.saturation,
        "FILLFACT": cfg.fill_factor,
        "NSTARS": len(star_image.truth.stars),
        "WCSAXES": 2, "CTYPE1": "RA---TAN", "CTYPE2": "DEC--TAN",
        "CUNIT1": "deg", "CUNIT2": "deg",
        "CRVAL1": att.ra, "CRVAL2": att.dec,
        "CRPIX1": v0 + 1.0, "CRPIX2": u0 + 1.0,
        "CD1_1": -s * scale, "CD1_2": c * scale, "CD2_1": -c * scale, "CD2_2": -s * scale,
    }


def write_star_image(star_image: StarImage, out_dir: str | Path, *, overwrite: bool = True
                     ) -> tuple[Path, Path]:
    """Write ``<out_dir>/<name>.fits`` and its ``.truth.json`` sidecar (atomically).

    Whole-count images within 16 bits are stored as unsigned 16-bit integers, others as float32.

    Returns
    -------
    (Path, Path)
        The FITS file and the sidecar.
    """
    from astropy.io import fits

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    path = out / f"{safe_name(star_image.truth.sequence, 'starsensor')}.fits"
    if path.exists() and not overwrite:
        raise FileExistsError(f"{path}: exists (pass overwrite=True to replace it)")
    data = star_image.image
    whole = star_image.config.quantize and float(np.max(data, initial=0)) <= UINT16_MAX
    data = data.astype(np.uint16) if whole else data.astype(np.float32)
    hdu = fits.PrimaryHDU(data)
    for key, value in fits_header(star_image).items():
        hdu.header[key] = value
    if star_image.truth.params.get("date_obs"):
        hdu.header["DATE-OBS"] = str(star_image.truth.params["date_obs"])
    atomic_write(path, lambda tmp: hdu.writeto(tmp, checksum=True))
    return path, write_truth(truth_path_for(path), star_image.truth)
