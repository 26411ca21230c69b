"""Engine version: part of every cache key and of every result's provenance."""

#: 0.2: the forward models converge to each night's least-squares optimum (the chord
#: fits of 0.1 stopped short where the residual does not vanish), and the CCF search
#: clips its coarse grid to each night's window (the BC 30 km/s crash).
#: 0.2.1: fitted strengths kept >= 0 and a non-finite residual rejected (saturated orders).
__version__ = "0.2.1"
