"""Engine version: part of every cache key and of every result's provenance."""

#: 0.2: the forward models converge to each night's least-squares optimum (the chord
#: fits of 0.1 stopped short where the residual does not vanish), and the CCF search
#: clips its coarse grid to each night's window (the BC 30 km/s crash).
#: 0.2.2: a step whose residual is not finite (exp overflow in a saturated band) is
#: rejected like one that raised it (0.2.0 accepted NaN costs).
__version__ = "0.2.2"
