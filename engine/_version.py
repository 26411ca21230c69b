"""Engine version: part of every cache key and of every result's provenance."""

#: 0.2: the forward models converge to each night's least-squares optimum (the chord
#: fits of 0.1 stopped short where the residual does not vanish), and the CCF search
#: clips its coarse grid to each night's window (the BC 30 km/s crash).
#: 0.2.2: a step whose residual is not finite (exp overflow in a saturated band) is
#: rejected like one that raised it (0.2.0 accepted NaN costs).
#: 0.2.3: the LSF operator's GEMMs from compiled code, the CCF peak search compiled, the
#: perfect model's noiseless start certified by one model evaluation: the same results
#: to rounding (<= 1e-9 m/s against 0.2.2; each fit within 1.4e-7 m/s of the optimum).
#: 0.2.4: the mismatched fit in two waves (pilot nights per state pair first, the other
#: nights started from the strengths their optima predict) and the CCF correlations per
#: 8 nights: the same optima to the fits' tolerance (<= 1e-7 m/s), the CCFs to rounding.
__version__ = "0.2.4"
