"""Helpers for the physics tests: reference data from taichi_mps/data (copied from the project's shared data)."""
from pathlib import Path

import numpy as np

DATA = Path(__file__).resolve().parent.parent / "taichi_mps" / "data"


def martin_moyce():
    """Martin & Moyce (1952) n^2 = 2 surge front: (T, Z) with T = t sqrt(2g/a), Z = x/a (Lethe's tabulation)."""
    d = np.loadtxt(DATA / "martin_moyce_1952_surge_front" / "lethe_martin_moyce_n2_2.csv", delimiter=",",
                   comments="#", skiprows=3)
    return d[:, 0], d[:, 1]


def front_error(t, front, a=0.2, g=9.81, window=(0.5, 2.5)):
    """Mean relative error of Z(T) against Martin & Moyce at the experiment's points inside the window."""
    T_ref, Z_ref = martin_moyce()
    T = t * np.sqrt(2 * g / a)
    Z = front / a
    m = (T_ref >= window[0]) & (T_ref <= window[1])
    Zs = np.interp(T_ref[m], T, Z)
    return float(np.mean(np.abs(Zs - Z_ref[m]) / Z_ref[m])), T_ref[m], Z_ref[m], Zs
