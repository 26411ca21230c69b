"""Physical constants as plain floats, units in comments (Starfish style).

Values are CODATA 2018 via :mod:`astropy.constants`, frozen here as floats so hot
loops never touch Quantity objects.
"""

from astropy import constants as _c

C_M_S: float = float(_c.c.to_value("m/s"))  # m/s, speed of light
C_KM_S: float = C_M_S / 1e3  # km/s
K_B: float = float(_c.k_B.to_value("J/K"))  # J/K, Boltzmann constant
H_PLANCK: float = float(_c.h.to_value("J s"))  # J s
AMU_KG: float = float(_c.u.to_value("kg"))  # kg, atomic mass unit
N_A: float = float(_c.N_A.to_value("1/mol"))  # 1/mol
C2_CM_K: float = 1.4387768775039338  # cm K, second radiation constant h c / k_B
LOSCHMIDT_CM3: float = 2.6867811e19  # cm^-3 at 273.15 K, 101325 Pa

__all__ = ["AMU_KG", "C2_CM_K", "C_KM_S", "C_M_S", "H_PLANCK", "K_B", "LOSCHMIDT_CM3", "N_A"]
