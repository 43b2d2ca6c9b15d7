"""A staring star sensor's toolkit: the book chapter's Sections 2.3-2.5 (Zhang, *Star
Identification*, 2017, chapter 2), for any sensor, not only GIIRS.

Modules (data flows top to bottom)
----------------------------------
projection
    Attitude to the rotation matrix M (2.13), direction vectors (2.15), perspective projection
    (2.16-2.17), radial and tangential distortion (2.18-2.20) and their inverses;
    :class:`StarSensor` with the chapter's sensors as presets (Table 2.3, Section 2.5.3).
image
    The digital star image (2.21-2.27): pixel-integrated Gaussian spots (``giirs.psf``), a
    fill factor, background, white noise, charge saturation (2.38), quantisation.
scene
    A star image for an attitude: the stars of the circular field (2.14, with the catalogue's
    cone search and apparent places), projection, positional noise, image and truth; FITS
    with its truth sidecar.
preprocess
    Low-pass templates, the multi-window global threshold and connected-component spots
    (Section 2.4.1).
centroiding
    Centre of mass (2.29), square weighting (2.30), threshold (2.31-2.32), the 1-D
    log-parabola Gaussian fit (2.34-2.36) and a 2-D pixel-integrated Gaussian fit behind one
    interface (Section 2.4.2), also per frame for the GIIRS pipeline.
scurve
    The pixel-frequency (S-curve) error model (2.41), its least-squares fit (2.42), calibration
    tables over magnitudes and the correction of centroids (Section 2.5).
giirs_scurve
    The S-curve of the GIIRS pipeline's centre of mass, calibrated on simulated sequences, and
    the correction of the paper's COM + LSF positions.

Nothing here is imported by ``import giirs.starsensor``: each module is imported on its own
(``centroiding`` by the pipeline must not bring astropy with it).
"""
