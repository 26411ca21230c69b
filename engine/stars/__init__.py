"""Stellar spectra: synthesis, PHOENIX, user files; normalisation and broadening.

Public entry points (see docs/stars.md): :data:`STARS`, :class:`StarPreset`,
:func:`load_star`, :class:`StellarSpectrum`, the sources in :mod:`engine.stars.sources`.
"""

from engine.stars.presets import STARS, StarPreset, get_star
from engine.stars.products import load_star, synthesize_star
from engine.stars.spectrum import StellarSpectrum

__all__ = ["STARS", "StarPreset", "StellarSpectrum", "get_star", "load_star", "synthesize_star"]
