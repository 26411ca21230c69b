"""Stellar spectra: synthesis, PHOENIX, user files; normalisation and broadening."""
