"""The K-band N2O of the products (PSG route) against molecfit's N2O transmission.

The reference is a molecfit/LBLRTM per-species transmission of N2O alone, 994-2483 nm,
uniform in ln(lambda) at step 4.84e-6 (R ~ 206,000 sampling), vacuum wavelengths
(checked: correlation 0.93-0.94 with PSG's vacuum N2O, 0.11-0.17 when read as air,
although its FITS column is labelled air), produced by ESO's pipeline for an X-shooter
observation at Paranal whose header records the airmass (``ESO TEL AIRM START/END``)
and the surface pressure (``ESO TEL AMBI PRES START/END``).  Compared per N2O band
(2.11 and 2.26 um):

- **line positions**: centre offsets (reference - engine, km/s) of Gaussians fitted to
  isolated lines (:func:`engine.atmosphere.validation_optical.gaussian_line_profiles`);
- **line shapes**: the fitted FWHMs of the same lines in both spectra (the products'
  N2O is PSG's, smoothed to R = 100,000);
- **depths at a matched airmass**: N2O is well mixed, so the reference's zenith column
  relative to the product's is ``P_ref / P_site`` and its slant column ``X_ref`` times
  that: the engine's optical depth scaled by ``a_expected = X_ref P_ref / P_site`` must
  give the reference's equivalent width ``W = integral (1 - T) dlambda``.  The fitted
  scale ``a`` (:func:`~engine.atmosphere.validation_optical.fit_scale_and_resolution`) is
  reported against it: it tests PSG's column calibration for N2O (the mean of the CO2
  and CH4 factors, :func:`engine.atmosphere.synthesis.psg_calibration`).

References: Smette et al. 2015, A&A 576, A77 (molecfit); Villanueva et al. 2018, JQSRT
217, 86 (PSG).
"""

from __future__ import annotations

from pathlib import Path
from typing import NotRequired, TypedDict

import numpy as np

from engine.atmosphere.validation_optical import (
    OpticalBand,
    ScaledModel,
    equivalent_width_nm,
    fit_scale_and_resolution,
    gaussian_line_profiles,
    model_at_scale,
    read_molecfit_fits,
)
from engine.data.layout import DataDir
from engine.grid import LogGrid

__all__ = ["N2O_BANDS", "MolecfitN2O", "N2oBandFit", "molecfit_n2o", "read_molecfit_observation"]

#: the N2O bands of the comparison (vacuum nm): the 2.11 and 2.26 um bands (6 and 9 % deep)
N2O_BANDS: tuple[OpticalBand, ...] = (
    OpticalBand("N2O 2.11", "n2o", 2095.0, 2135.0),
    OpticalBand("N2O 2.26", "n2o", 2240.0, 2285.0),
)


def read_molecfit_observation(path: Path) -> dict[str, float]:
    """Airmass and surface pressure (hPa) of the observation a molecfit file was made for.

    Means of the FITS primary header's ``ESO TEL AIRM START/END`` and ``ESO TEL AMBI
    PRES START/END``; raises ``KeyError`` naming the keyword when one is absent.
    """
    from astropy.io import fits

    hdr = fits.getheader(path, 0)
    out = {}
    for name, key in (("airmass", "ESO TEL AIRM"), ("pressure_hpa", "ESO TEL AMBI PRES")):
        vals = []
        for end in ("START", "END"):
            k = f"{key} {end}"
            if k not in hdr:
                raise KeyError(f"{path.name}: no {k!r} in the primary header")
            vals.append(float(hdr[k]))
        out[name] = float(np.mean(vals))
    return out


class N2oBandFit(TypedDict):
    """One band of :func:`molecfit_n2o`."""

    scale: float
    scale_over_expected: float
    resolving_power: float
    rms: float
    correlation: float
    n_lines: int
    offset_km_s: float
    offset_sd_km_s: float
    fwhm_ratio: float
    ew_ref_nm: float
    ew_model_nm: float
    ew_matched_nm: float
    ew_ratio_matched: float


class MolecfitN2O(TypedDict):
    """:func:`molecfit_n2o`: the observation, the engine's surface pressure, per band."""

    observation: dict[str, float]
    bands: dict[str, N2oBandFit]
    #: with a band at least
    surface_pressure_hpa: NotRequired[float]
    expected_scale: NotRequired[float]


def molecfit_n2o(data: DataDir, path: Path, *, site: str = "kitt_peak", month: int = 1,
                 bands: tuple[OpticalBand, ...] = N2O_BANDS, pad_nm: float = 1.0) -> MolecfitN2O:
    """Each N2O band: the product's synthesis (PSG route) fitted to the molecfit reference.

    Returns
    -------
    dict
        ``observation`` (:func:`read_molecfit_observation`), ``surface_pressure_hpa`` of
        the engine's state, ``expected_scale`` (``X_ref P_ref / P_site``) and ``bands``:
        per band ``scale`` (fitted), ``scale_over_expected``, ``resolving_power`` (free
        fit), ``rms``, ``correlation``, ``n_lines``, ``offset_km_s`` (median), ``offset_sd_km_s``,
        ``fwhm_ratio`` (median reference/engine), ``ew_ref_nm``, ``ew_model_nm`` (at the
        fitted scale), ``ew_matched_nm`` (at ``expected_scale``), ``ew_ratio_matched``
        (reference / matched).
    """
    from engine.atmosphere.synthesis import AtmosphereSpec, synthesize

    wave, flux = read_molecfit_fits(path)
    obs = read_molecfit_observation(path)
    out: MolecfitN2O = {"observation": obs, "bands": {}}
    for b in bands:
        sel = (wave > b.min_nm) & (wave < b.max_nm)
        wl, ref = wave[sel], flux[sel]
        grid = LogGrid.covering(b.min_nm - pad_nm, b.max_nm + pad_nm)
        tau, meta = synthesize(data, AtmosphereSpec(site, month), grid, species=(b.species,))
        p_site = float(meta["surface_pressure_hpa"])
        expected = obs["airmass"] * obs["pressure_hpa"] / p_site
        out["surface_pressure_hpa"], out["expected_scale"] = p_site, expected
        fit = fit_scale_and_resolution(grid, tau[b.species], wl, ref)
        model = fit["fit"].model
        prof = gaussian_line_profiles(wl, ref, model)
        res: ScaledModel = {"grid": grid, "tau": tau[b.species], "wavelength_nm": wl,
               "resolving_power": fit["resolving_power"]}
        ew_ref = equivalent_width_nm(wl, ref)
        ew_matched = equivalent_width_nm(wl, model_at_scale(res, expected))
        out["bands"][b.name] = {
            "scale": fit["scale"], "scale_over_expected": fit["scale"] / expected,
            "resolving_power": fit["resolving_power"], "rms": fit["rms"],
            "correlation": float(np.corrcoef(ref, model)[0, 1]),
            "n_lines": int(prof.offset_km_s.size),
            "offset_km_s": float(np.median(prof.offset_km_s)) if prof.offset_km_s.size else float("nan"),
            "offset_sd_km_s": float(np.std(prof.offset_km_s)) if prof.offset_km_s.size else float("nan"),
            "fwhm_ratio": float(np.median(prof.width_ratio)) if prof.offset_km_s.size else float("nan"),
            "ew_ref_nm": ew_ref, "ew_model_nm": equivalent_width_nm(wl, model),
            "ew_matched_nm": ew_matched, "ew_ratio_matched": ew_ref / ew_matched,
        }
    return out
