"""giirs: star sensing for the GIIRS instrument of Fengyun-4A.

Fixed-noise removal, segmentation, fusion, trajectory detection, star recognition and
trajectory-fitted centroids (Zhang et al., IEEE Access 2019), the paper's simulator, and the
star-catalogue and star-sensor toolkit of Zhang (2017), chapter 2.

Where things are, in the order the data flows (each module's docstring says more):

Input
    ``sequence`` (the ``Sequence`` and its FITS/NPZ files), ``contract`` (what a header and
    cube may hold), ``fits_cube`` (fast FITS reading), ``instrument`` (detector constants),
    ``geometry`` (pixel conventions of DESIGN.md section 1).
Stages (plain functions, arrays in and out)
    ``noise`` (Eq. 1, 4, 5) and ``noise_stats``, ``segment`` (Eq. 6-7), ``fusion`` (Eq. 8 and
    the co-moving stack), ``detection`` (stack and line detectors, frame checks), ``tracks``
    (candidates and their evidence), ``centroid`` (Eq. 12), ``measure`` (one track's centres,
    line fit and PSF fit), ``fit`` (the fits: ``line_fit`` for Eq. 13-14, the trajectory-
    constrained PSF fit on ``track_model``, with ``psf``, ``misfit`` and ``robust``),
    ``psf_calibration`` (PSF widths from many sequences), ``field`` and ``recognition`` (which
    catalogue star is which), ``navigation`` (offsets to the catalogue).
Composition and output
    ``pipeline`` (``process``: sequence in, result out), ``recorder`` (the hook that sees every
    intermediate; Rerun lives only in the top-level ``viz`` package), ``result`` (the record of
    DESIGN.md section 3), ``outputs`` (atomic, safely named files), ``batch`` (many files, one
    machine or a Dask cluster), ``parallel`` (worker processes for simulations).
Truth and evaluation
    ``simulate`` (Section IV-A simulator, presets, stray light), ``projection`` (Eq. 15-18),
    ``truth`` (the sidecar of a simulated sequence), ``evaluate`` (DESIGN.md section 4 and the
    Cramer-Rao bound), ``reproduce`` (one module per table or figure), ``gpi`` (the paper's
    baseline detector).
Toolkits
    ``catalog`` (Hipparcos-2, apparent places, partitions, guide stars, double stars),
    ``starsensor`` (chapter 2.3-2.5: image simulation, preprocessing, centroiding, S-curve).
Command line
    ``cli`` and ``commands`` (one sub-command per module).
"""

from giirs import instrument
from giirs.sequence import Sequence, SequenceError, read_sequence, write_sequence

__version__ = "0.1.0"

__all__ = ["Sequence", "SequenceError", "instrument", "read_sequence", "write_sequence",
           "__version__"]
