"""Independent anchors of the presets' stellar RV information, and the presets' own figures.

The anchors are photon-limited RV precisions per photometric band computed by other
groups from other model atmospheres and line lists.  The ones kept here are
BT-Settl model spectra (Allard, Homeier & Freytag 2012, Phil. Trans. R. Soc. A 370,
2765) reduced to a quality factor ``Q`` per 20 nm chunk by the public ``rvprec``
tool (G. Stefansson, github.com/gummiks/rvprec), recomputed into
``sigma = c / (Q sqrt(N_e))`` at SNR 100 per pixel, R = 120,000, 3 pixels per
resolution element, no telluric mask, chunks combined in quadrature over each band,
[M/H] = 0 (the presets' convention: see ``docs/fidelity.md``).

Matching a preset.  The M2V preset (3563 K, log g 4.8, v sin i 2 km/s) lies between
the BT-Settl columns 3500/5.0, 3600/4.5 and 3600/5.0, computed at v sin i 1 and 3 km/s;
its anchor value is the geometric mean of the 1 and 3 km/s values of the nearest
column (3600/5.0), and ``low``/``high`` span all three columns at both rotations.
The G2V preset (5772 K, 4.44) has one column, 5800/4.5: the anchor is the geometric
mean of its two rotations, which also bound the spread.  Neither matches the
presets' metallicity (M2V has [M/H] = -0.38): that is one listed difference.

:func:`preset_photon_limits` computes the presets' figures with the simulation's own
photon-limit code (:func:`engine.sim.methods.photon.photon_sigma_snr1`): the star on each
order's pixels through the Gaussian LSF operator ``K``, the analytic derivative of the
B-spline interpolant, orders of constant d(lambda)/lambda over the fiducial
350-2500 nm (230 orders), and a band's limit
``sigma_band = (sum_i sigma_i^-2)^(-1/2)`` over the orders whose centre lies in the
band, exactly as the study's tables (``engine.sim.budget``) report it at injected RV 0.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray
from scipy.ndimage import spline_filter1d

from engine.data.layout import DataDir
from engine.grid import LogGrid
from engine.sim.methods.photon import photon_sigma_snr1
from engine.sim.setup.orders import BandedLSF, order_edges_nm, order_geometry, shift_taps, shift_weights
from engine.sim.setup.ranges import BANDS, WavelengthRange
from engine.stars.btsettl_columns import SEQUENCE_COLUMNS_M_S

if TYPE_CHECKING:
    from engine.data.products import Product

__all__ = ["ANCHORS", "KNOWN_DIFFERENCES", "NEAR_FRACTION", "PhotonAnchor", "anchor", "order_photon_limits",
           "photon_limits", "preset_photon_limits", "synthesised_photon_limits", "verdict"]

FloatArray = NDArray[np.float64]

#: the fiducial order layout of the study (engine.sim.SimulationConfig defaults)
FIDUCIAL_MIN_NM = 350.0
FIDUCIAL_MAX_NM = 2500.0
FIDUCIAL_N_ORDERS = 230
_SPLINE_ORDER = 5
_TRUNCATION_SIGMA = 5.0


@dataclass(frozen=True)
class PhotonAnchor:
    """One independent photon-limited precision of a preset's band.

    Attributes
    ----------
    star : str
        Preset id, ``"M2V"`` or ``"G2V"``.
    band : str
        A :data:`engine.sim.setup.ranges.BANDS` id (``"B"`` ... ``"K"``).
    sigma_m_s : float
        The anchor's photon limit in the presets' convention (SNR 100 per pixel,
        R = 120,000, 3 px per resolution element), m/s.
    low_m_s, high_m_s : float
        Spread of defensible anchor values (matched Teff/log g/v sin i columns), m/s.
    source : str
        Citation, in words.
    """

    star: str
    band: str
    sigma_m_s: float
    low_m_s: float
    high_m_s: float
    source: str

    def __post_init__(self) -> None:
        if self.band not in BANDS:
            raise ValueError(f"anchor band {self.band!r} not in {list(BANDS)}")
        if not 0.0 < self.low_m_s <= self.sigma_m_s <= self.high_m_s:
            raise ValueError(f"anchor {self.star} {self.band}: need 0 < low <= sigma <= high, got "
                             f"{self.low_m_s}, {self.sigma_m_s}, {self.high_m_s}")


_BTSETTL = ("BT-Settl (Allard et al. 2012) through the rvprec Q tables (Stefansson, gummiks/rvprec), "
            "SNR 100 per pixel, R = 120,000, 3 px, [M/H] = 0, no telluric mask")

#: BT-Settl photon limits (m/s) per band: {(Teff, log g): (v sin i = 1 km/s, v sin i = 3 km/s)}
BTSETTL_M_S: dict[str, dict[tuple[int, float], tuple[float, float]]] = {
    "B": {(3600, 5.0): (0.419, 0.564), (3600, 4.5): (0.358, 0.488), (3500, 5.0): (0.392, 0.539),
          (5800, 4.5): (0.497, 0.606)},
    "V": {(3600, 5.0): (0.490, 0.700), (3600, 4.5): (0.437, 0.630), (3500, 5.0): (0.434, 0.629),
          (5800, 4.5): (1.000, 1.199)},
    "R": {(3600, 5.0): (0.442, 0.623), (3600, 4.5): (0.421, 0.602), (3500, 5.0): (0.397, 0.563),
          (5800, 4.5): (1.602, 1.888)},
    "I": {(3600, 5.0): (1.236, 1.672), (3600, 4.5): (1.069, 1.462), (3500, 5.0): (1.046, 1.441),
          (5800, 4.5): (2.208, 2.536)},
    "Z": {(3600, 5.0): (1.776, 2.221), (3600, 4.5): (1.575, 2.008), (3500, 5.0): (1.616, 2.079),
          (5800, 4.5): (2.247, 2.556)},
    "Y": {(3600, 5.0): (2.064, 2.670), (3600, 4.5): (2.012, 2.604), (3500, 5.0): (1.941, 2.539),
          (5800, 4.5): (3.270, 3.590)},
    "J": {(3600, 5.0): (3.140, 3.464), (3600, 4.5): (2.916, 3.278), (3500, 5.0): (3.047, 3.412),
          (5800, 4.5): (3.141, 3.341)},
    "H": {(3600, 5.0): (1.822, 2.114), (3600, 4.5): (1.578, 1.867), (3500, 5.0): (1.721, 2.026),
          (5800, 4.5): (2.539, 2.689)},
    "K": {(3600, 5.0): (1.588, 1.863), (3600, 4.5): (1.436, 1.709), (3500, 5.0): (1.480, 1.761),
          (5800, 4.5): (2.843, 2.828)},
}
for _col, _bands in SEQUENCE_COLUMNS_M_S.items():  # the dwarf sequence's (engine.stars.btsettl_columns)
    for _band, _pair in _bands.items():
        BTSETTL_M_S[_band][_col] = _pair
#: BT-Settl columns matched to each preset: (nearest column, columns spanning the spread).
#: The dwarf-sequence presets: the column nearest in (Teff / 100 K, log g / 0.5 dex), the
#: cooler one on a tie, and the spread over the columns bracketing the preset in Teff and
#: log g (rvprec has log g 4.5 and 5.0 only: a preset outside keeps the nearer one).  F5V
#: and F8V have none: rvprec's tables end at 5900 K.
_MATCH: Mapping[str, tuple[tuple[int, float], tuple[tuple[int, float], ...]]] = {
    "M2V": ((3600, 5.0), ((3600, 5.0), (3600, 4.5), (3500, 5.0))),
    "G2V": ((5800, 4.5), ((5800, 4.5),)),
    "G8V": ((5500, 4.5), ((5400, 4.5), (5500, 4.5))),
    "K0V": ((5300, 4.5), ((5200, 4.5), (5300, 4.5), (5200, 5.0), (5300, 5.0))),
    "K2V": ((5100, 4.5), ((5100, 4.5), (5100, 5.0))),
    "K5V": ((4400, 4.5), ((4400, 4.5), (4500, 4.5), (4400, 5.0), (4500, 5.0))),
    "K7V": ((4100, 4.5), ((4100, 4.5), (4100, 5.0))),
    "M0V": ((3800, 4.5), ((3800, 4.5), (3900, 4.5), (3800, 5.0), (3900, 5.0))),
    "M4V": ((3200, 5.0), ((3200, 4.5), (3300, 4.5), (3200, 5.0), (3300, 5.0))),
    "M5V": ((3100, 5.0), ((3000, 5.0), (3100, 5.0))),
}


def _btsettl_anchor(star: str, band: str) -> PhotonAnchor:
    nearest, spread = _MATCH[star]
    v1, v3 = BTSETTL_M_S[band][nearest]
    values = [v for col in spread for v in BTSETTL_M_S[band][col]]
    return PhotonAnchor(star=star, band=band, sigma_m_s=math.sqrt(v1 * v3), low_m_s=min(values),
                        high_m_s=max(values), source=_BTSETTL)


ANCHORS: tuple[PhotonAnchor, ...] = tuple(_btsettl_anchor(s, b) for s in _MATCH for b in BANDS)


#: the fraction within which an engine figure is reported "within 30 %" of the anchor
NEAR_FRACTION = 0.30
_M_OPTICAL = ("the M2V's optical gaps at [M/H] = 0: no 48TiO line pattern, no VO/CaH/CrH/ZrO in the pinned "
              "lists ({fit:.2f}x with the presets' pseudo-continuum; SME's continuum, the on-demand "
              "normalisation, adds {norm:.2f}x, measured)")
#: the on-demand K7 and M dwarfs ([M/H] = 0; TiO bands begin at K7): the M2V's line-list gaps, and
#: SME's continuum (their normalisation) on top.  (engine / anchor with the presets' pseudo-continuum
#: fit, the factor SME's continuum adds), both measured on the same synthesis over 349-2506 nm
#: (docs/fidelity.md, item 5)
_TIO_BANDS_MEASURED: Mapping[tuple[str, str], tuple[float, float]] = {
    ("K7V", "V"): (1.49, 1.01), ("K7V", "R"): (1.34, 1.01),
    ("M0V", "V"): (1.45, 1.02), ("M0V", "R"): (1.72, 1.02),
    ("M4V", "B"): (1.53, 1.08), ("M4V", "V"): (1.71, 1.12),
    ("M4V", "R"): (1.82, 1.10), ("M4V", "I"): (1.52, 1.01),
    ("M5V", "B"): (1.70, 1.15), ("M5V", "V"): (1.80, 1.20), ("M5V", "R"): (1.94, 1.16),
    ("M5V", "I"): (1.52, 1.02), ("M5V", "Z"): (1.30, 1.02),
}
#: measured, documented causes of the bands that differ from the anchor by more than 30 %
#: (docs/fidelity.md, "What differs, and why", where each figure is measured)
KNOWN_DIFFERENCES: Mapping[tuple[str, str], str] = {
    ("M2V", "V"): "no 48TiO line pattern, no VO/CaH/CrH/ZrO in the pinned lists (information-poor where "
                  "BT-Settl is richest), and [M/H] -0.38 vs the anchors' 0 (0.81x at 550 nm, measured)",
    ("M2V", "R"): "no 48TiO line pattern, no VO/CaH in the pinned lists (no TiO: 2.36x at 705 nm, "
                  "measured), and [M/H] -0.38 vs the anchors' 0 (0.68x at 705 nm, measured)",
    ("M2V", "I"): "no 48TiO line pattern, no VO/CaH/CrH/ZrO in the pinned lists, and [M/H] -0.38 vs "
                  "the anchors' 0 (0.88x at 850 nm, measured)",
    ("M2V", "J"): "room-temperature water and no FeH/VO pseudo-continuum detail; the engine's J/H = 2.34 "
                  "matches the empirical SPIRou M2 dwarfs (1.82-2.38), not BT-Settl (1.68)",
    ("G2V", "K"): "weak high-excitation atomic lines missing from linemake (50 % of the solar K-band lines "
                  "shallower than 1 % in the product, measured); BT-Settl's solar K disagrees with Beatty "
                  "& Gaudi's M/G ratio, which brackets the engine",
    **{key: _M_OPTICAL.format(fit=fit, norm=norm) for key, (fit, norm) in _TIO_BANDS_MEASURED.items()},
}


def verdict(a: PhotonAnchor, value_m_s: float) -> tuple[str, str]:
    """``(status, verdict)`` of an engine figure against an anchor, never with a widened tolerance.

    ``("pass", "within the spread")`` inside ``[low, high]``; ``("near", "within 30 % ...")``
    when ``|value / anchor - 1| <= 0.30``; ``("differs", "differs: <cause>")`` beyond, where
    :data:`KNOWN_DIFFERENCES` holds the measured cause; ``("fail", ...)`` otherwise.
    """
    ratio = value_m_s / a.sigma_m_s
    if a.low_m_s <= value_m_s <= a.high_m_s:
        return "pass", "within the spread"
    if abs(ratio - 1.0) <= NEAR_FRACTION:
        return "near", f"within 30 % (engine / anchor {ratio:.2f}), outside the spread"
    cause = KNOWN_DIFFERENCES.get((a.star, a.band))
    if cause is not None:
        return "differs", f"differs: engine / anchor {ratio:.2f}; {cause} (docs/fidelity.md)"
    return "fail", f"differs by {ratio:.2f}x with no documented cause: investigate before quoting this band"


def anchor(star: str, band: str) -> PhotonAnchor:
    """The anchor of one preset's band (KeyError listing the valid pairs otherwise)."""
    for a in ANCHORS:
        if a.star == star and a.band == band:
            return a
    raise KeyError(f"no anchor for {star!r} {band!r}; have stars {sorted(_MATCH)} and bands {list(BANDS)}")


def order_photon_limits(grid: LogGrid, flux: FloatArray, edges_nm: FloatArray, *,
                        snr: float = 100.0, resolving_power: float = 120_000.0,
                        sampling_px_per_resel: float = 3.0,
                        orders: NDArray[np.intp] | None = None) -> FloatArray:
    """Photon-limited sigma (m/s) of each order at continuum SNR ``snr`` per pixel.

    Per order ``sigma = c / (snr sqrt(sum_i (dF/dln lambda)_i^2 / F_i))`` (Bouchy et al.
    2001, eq. 8) with ``F = K S`` and ``dF/dln lambda = K S' / h``, where ``S`` is the
    quintic B-spline interpolant of the native spectrum and ``K`` the order's Gaussian
    LSF and pixel sampling (:class:`engine.sim.setup.orders.BandedLSF`): the simulation's
    photon limit of an unshifted star.

    Parameters
    ----------
    grid : LogGrid
        Native grid of ``flux``; it must reach the LSF wings of every order.
    flux : ndarray
        Continuum-normalised stellar flux on ``grid``.
    edges_nm : ndarray
        Order edges (n_orders + 1), vacuum nm.
    orders : ndarray of int, optional
        Only these orders are computed (the others are ``inf``).
    """
    if not snr > 0.0:
        raise ValueError(f"snr={snr}: must be > 0 (SNR per pixel)")
    f = np.asarray(flux, dtype=np.float64)
    coef = spline_filter1d(f, order=_SPLINE_ORDER, mode="mirror")
    w, dw = shift_weights(np.zeros(1), _SPLINE_ORDER)
    taps = shift_taps(_SPLINE_ORDER)
    first = -int(taps[0])

    def along(weights: FloatArray) -> FloatArray:  # sum_m weights_m c[i - m], m = taps
        return np.convolve(coef, weights)[first: first + coef.size]

    s, ds = along(w[0]), along(dw[0])
    out = np.full(len(edges_nm) - 1, np.inf)
    for i in (range(out.size) if orders is None else orders):
        i = int(i)
        geom = order_geometry(i, float(edges_nm[i]), float(edges_nm[i + 1]), resolving_power,
                              sampling_px_per_resel, grid.step, _TRUNCATION_SIGMA)
        a = geom.seg_start - grid.start
        b = a + geom.seg_n
        if a < 0 or b > grid.n:
            raise ValueError(f"order {i} ({geom.min_nm:.3f}-{geom.max_nm:.3f} nm) needs native samples "
                             f"beyond the spectrum's {grid.min_nm:.3f}-{grid.max_nm:.3f} nm; widen it")
        lsf = BandedLSF(geom, grid.step, _TRUNCATION_SIGMA)
        out[i] = photon_sigma_snr1(lsf(s[a:b]), lsf(ds[a:b]) / grid.step) / snr
    return out


def photon_limits(grid: LogGrid, flux: FloatArray, ranges: Mapping[str, WavelengthRange], *,
                  edges_nm: FloatArray | None = None, snr: float = 100.0,
                  resolving_power: float = 120_000.0,
                  sampling_px_per_resel: float = 3.0) -> dict[str, float]:
    """Photon limit (m/s) of each range: ``(sum_i sigma_i^-2)^(-1/2)`` over its orders.

    An order counts in a range when its centre (geometric mean of its edges) lies in
    ``[min_nm, max_nm]``, as in :func:`engine.sim.budget`.  ``edges_nm`` defaults to
    the study's 230 orders over 350-2500 nm; a range holding no order gives ``inf``.
    """
    if edges_nm is None:
        edges_nm = order_edges_nm(FIDUCIAL_MIN_NM, FIDUCIAL_MAX_NM, FIDUCIAL_N_ORDERS)
    edges = np.asarray(edges_nm, dtype=np.float64)
    centre = np.sqrt(edges[:-1] * edges[1:])
    keep = np.zeros(centre.size, dtype=bool)
    for r in ranges.values():
        keep |= (centre >= r.min_nm) & (centre <= r.max_nm)
    sigma = order_photon_limits(grid, flux, edges, snr=snr, resolving_power=resolving_power,
                                sampling_px_per_resel=sampling_px_per_resel,
                                orders=np.flatnonzero(keep))  # only the orders some range uses
    out = {}
    for rid, r in ranges.items():
        sel = (centre >= r.min_nm) & (centre <= r.max_nm)
        info = float(np.sum(sigma[sel] ** -2.0)) if sel.any() else 0.0
        out[rid] = 1.0 / math.sqrt(info) if info > 0.0 else math.inf
    return out


def preset_photon_limits(data: DataDir, star: str, *, snr: float = 100.0,
                         resolving_power: float = 120_000.0,
                         sampling_px_per_resel: float = 3.0,
                         product: Product | None = None) -> dict[str, float]:
    """Per-band photon limits (m/s, band id -> sigma) of a preset from its built product.

    The study's orders (230 over 350-2500 nm) through the simulation's photon-limit
    code (:func:`order_photon_limits`), bands as in :data:`engine.sim.setup.ranges.BANDS`.
    ``product`` reads another product of the preset (default ``stars/<star>``; e.g.
    ``engine.stars.phoenix_products.phoenix_star_product(star)``).

    Raises
    ------
    engine.data.products.ProductError
        The star product is missing or stale (the message says how to build it).
    """
    from engine.stars.ondemand import is_on_demand
    from engine.stars.products import load_star

    if is_on_demand(star) and product is None:
        return synthesised_photon_limits(data, star, snr=snr, resolving_power=resolving_power,
                                         sampling_px_per_resel=sampling_px_per_resel)
    spec = load_star(data, star, product=product)
    return photon_limits(spec.grid, np.asarray(spec.flux), BANDS, snr=snr, resolving_power=resolving_power,
                         sampling_px_per_resel=sampling_px_per_resel)


def synthesised_photon_limits(data: DataDir, star: str, *, snr: float = 100.0,
                              resolving_power: float = 120_000.0,
                              sampling_px_per_resel: float = 3.0) -> dict[str, float]:
    """Per-band photon limits of an on-demand star, for the bands whose segments are all cached.

    Never synthesises: a band is computed only when every segment its orders read
    (:func:`engine.stars.ondemand.is_synthesised`) exists, from the spectrum a simulation
    reads (:func:`engine.stars.ondemand.ondemand_star`); the other bands are absent.
    """
    from engine.stars.ondemand import is_synthesised, ondemand_star
    from engine.stars.presets import get_star

    preset = get_star(star)
    edges = order_edges_nm(FIDUCIAL_MIN_NM, FIDUCIAL_MAX_NM, FIDUCIAL_N_ORDERS)
    centre = np.sqrt(edges[:-1] * edges[1:])
    margin = math.exp(2.0e-3)  # 600 km/s: beyond every order's LSF wings (5 sigma at R >= 1000)
    out = {}
    for bid, band in BANDS.items():
        sel = np.flatnonzero((centre >= band.min_nm) & (centre <= band.max_nm))
        if sel.size == 0:
            continue
        lo, hi = float(edges[sel[0]]) / margin, float(edges[sel[-1] + 1]) * margin
        if not is_synthesised(data, preset, lo, hi):
            continue
        spec = ondemand_star(data, preset, lo, hi)
        out[bid] = photon_limits(spec.grid, np.asarray(spec.flux), {bid: band}, snr=snr,
                                 resolving_power=resolving_power,
                                 sampling_px_per_resel=sampling_px_per_resel)[bid]
    return out
