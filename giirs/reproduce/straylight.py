"""Stray light far beyond the paper's midnight: what each point-source check does (ablation).

For every strength G of the glare setting (:mod:`giirs.simulate.glare`) star-free sequences
and sequences with one of the paper's stars (:func:`giirs.simulate.schedule.glare_night`) go
through our pipeline with all the point-source checks of :mod:`giirs.detection.point_source`,
with each one removed in turn, with none, and without the stack detector's sky maps
(:mod:`giirs.detection.sky_map`: the SNR against the local noise, no candidates next to
extended saturated structures). The table gives, per strength and
configuration, the false star tracks (reported stars that are no true star) on the star-free
sequences, the wrong centroids (status ok, target more than 0.5 px off) and the execution
success on the sequences with a star, and the printed goals: no false star track on the
star-free sequences at any strength, wrong centroids <= 0.5 %, with all checks.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pandas as pd

from giirs.detection import DetectionConfig
from giirs.detection.point_source import CHECKS
from giirs.parallel import parallel_map
from giirs.pipeline import PipelineConfig
from giirs.reproduce import Reproduction, cache
from giirs.reproduce.common import cache_dir_for
from giirs.reproduce.table8_eval import evaluate
from giirs.simulate.glare import GLARE_STRENGTHS
from giirs.simulate.schedule import glare_night

__all__ = ["VARIANTS", "variant_config", "run"]

#: The configurations compared: all checks, each removed in turn, none.
VARIANTS: tuple[str, ...] = ("all checks", *(f"without {c}" for c in CHECKS), "no checks",
                             "all checks, no sky maps", "no checks, no sky maps")
#: Goal on the wrong centroids with all checks, percent of the sequences with a star.
MAX_WRONG_PCT = 0.5
#: Record version of the cached rows.
VERSION = 1
#: Sequences per strength and kind (star-free, with a star): default and --full (a night
#: every 20 / 6 minutes over 22:30-01:30 gives 9 / 30).
SMALL_STEP, FULL_STEP = 20.0, 6.0


def variant_config(variant: str) -> PipelineConfig:
    """Our pipeline with the point-source checks of ``variant`` (:data:`VARIANTS`); "no sky
    maps": without the local-noise SNR and the saturation guard of the stack detector
    (``giirs.detection.sky_map``)."""
    maps = not variant.endswith(", no sky maps")
    variant = variant.removesuffix(", no sky maps")
    if variant == "all checks":
        checks = CHECKS
    elif variant == "no checks":
        checks = ()
    elif variant.startswith("without ") and variant[8:] in CHECKS:
        checks = tuple(c for c in CHECKS if c != variant[8:])
    else:
        raise ValueError(f"unknown variant {variant!r}; choose from {VARIANTS}")
    return PipelineConfig(detection=DetectionConfig(point_checks=checks, sky_maps=maps))


@dataclasses.dataclass(frozen=True)
class _Job:
    strength: float
    stars: bool
    k: int
    step: float
    seed: int

    @property
    def key(self) -> str:
        return f"{self.strength:g}/{int(self.stars)}/{self.k}/{self.step:g}/{self.seed}"


def _night(strength: float, stars: bool, step: float, seed: int):
    return glare_night(strength, step_minutes=step, seed=seed, stars=None if stars else False)


def _evaluate_night(args: tuple[float, bool, float, int]) -> list[dict]:
    strength, stars, step, seed = args
    rows = []
    for k, (seq, truth) in enumerate(_night(strength, stars, step, seed)):
        key = _Job(strength, stars, k, step, seed).key
        for variant in VARIANTS:
            out = evaluate(seq, truth, "ours", variant_config(variant)).to_json()
            rows.append({"key": key, "variant": variant, **out})
    return rows


def _decode(doc: object) -> list[dict]:
    if not (isinstance(doc, list) and all(isinstance(r, dict) for r in doc)):
        raise ValueError("not a list of rows")
    return doc


def run(*, full: bool = False, seed: int = 0, out_dir: Path | None = None,
        progress: bool = True, workers: int | None = None,
        step: float | None = None) -> Reproduction:
    """The stray-light ablation (module docstring); ``step`` (minutes between a night's
    sequences) overrides the sample's."""
    step = float(step or (FULL_STEP if full else SMALL_STEP))
    nights = [(g, stars, step, seed) for g in GLARE_STRENGTHS for stars in (False, True)]
    known: dict[str, list[dict]] = {}
    path = key = None
    cache_dir = cache_dir_for(out_dir)
    if cache_dir is not None:
        key = cache.cache_key(VERSION)
        path = Path(cache_dir) / f"straylight_{key}.json"
        for rows in cache.read_cache(path, VERSION, key, _decode):
            known[rows[0]["night"]] = rows
    names = {n: f"{n[0]:g}/{int(n[1])}/{n[2]:g}/{n[3]}" for n in nights}
    todo = [n for n in nights if names[n] not in known]
    for n, rows in zip(todo, parallel_map(_evaluate_night, todo, progress=progress,
                                          workers=2 if workers is None else workers,
                                          desc="straylight"), strict=True):
        known[names[n]] = [{"night": names[n], **r} for r in rows] or [{"night": names[n]}]
    if path is not None and todo:
        cache.write_cache(path, VERSION, key, known.values())
    frame = pd.DataFrame([r for n in nights for r in known[names[n]] if "variant" in r])
    table, goals = _tabulate(frame)
    per_kind = int((frame.variant == VARIANTS[0]).sum() / len(GLARE_STRENGTHS) / 2)
    notes = (f"A night (local 22:30-01:30) every {step:g} min per strength and kind, seed "
             f"{seed}: {per_kind}"
             " star-free sequences and as many with one of the paper's stars per strength, "
             "sigma_n = 4. G: the glow at the Sun-facing edge in units of the 12-bit range, plus "
             "2-4 saturated ghosts moving and growing. False tracks: reported stars that are "
             "no true star, on the star-free sequences (sequences with any in brackets). "
             "Wrong: status ok, target more than 0.5 px off (or no true star). Checks: "
             "giirs.detection.point_source.\n\n" + "\n".join(f"- {g}" for g in goals))
    return Reproduction("straylight", "Stronger stray light: point-source checks (ablation)",
                        table, notes)


def _tabulate(frame: pd.DataFrame) -> tuple[pd.DataFrame, list[str]]:
    rows, goals = {}, []
    for g in GLARE_STRENGTHS:
        for variant in VARIANTS:
            d = frame[(frame["strength"] == g) & (frame["variant"] == variant)]
            empty, star = d[~d["has_star"]], d[d["has_star"]]
            false = int(empty["false_tracks"].sum())
            seqs = int((empty["false_tracks"] > 0).sum())
            wrong = 100.0 * float(d["wrong"].mean()) if len(d) else float("nan")
            success = 100.0 * float(star["success"].mean()) if len(star) else float("nan")
            rows[(f"G = {g:g}", variant)] = {
                "false tracks, star-free": f"{false} ({seqs} of {len(empty)})",
                "wrong centroids %": wrong,
                "success % (with a star)": success,
                "rejected (status)": int((star["status"] == "rejected").sum()),
                "ms per sequence (median)": float(np.median(d["elapsed_ms"])) if len(d)
                else float("nan"),
            }
            if variant == "all checks":
                goals.append(f"{'PASS' if false == 0 else 'FAIL'}: G = {g:g}, {false} false "
                             f"star tracks on {len(empty)} star-free sequences (goal 0)")
                goals.append(f"{'PASS' if wrong <= MAX_WRONG_PCT else 'FAIL'}: G = {g:g}, "
                             f"wrong centroids {wrong:.2f} % (goal <= {MAX_WRONG_PCT:g} %)")
    table = pd.DataFrame(rows).T
    table.index = [f"{a}, {b}" for a, b in table.index]
    table.index.name = "strength, checks"
    return table, goals
