"""Kinematic hunting wavelength of a bogie (Klingel, dissertation eq. 5.9).

``L_h = 2 pi sqrt( b r / lambda * (1 + (S0 / (2 b))^2) )`` with ``r`` the rolling radius,
``2b`` the distance between the wheel-rail contact points, ``S0`` the axle spacing of the bogie and
``lambda`` the effective conicity (the dissertation calls it the contact angle).  With the
dissertation's local train (S0 = 2.25 m, 2b = 1.067 m, 2r = 0.81 m, lambda = 1/40) L_h = 43.1 m,
which is where the measured lateral PSDs show a hump (35-45 m).
"""

from __future__ import annotations

import math

__all__ = ["hunting_frequency_hz", "hunting_wavelength_m"]


def hunting_wavelength_m(rolling_radius_m=0.405, contact_distance_m=1.067, axle_spacing_m=2.25,
                         conicity=1.0 / 40.0):
    """Bogie hunting wavelength, eq. 5.9.

    Parameters
    ----------
    rolling_radius_m : float
        Wheel rolling radius r at the tread centre, m (dissertation: 0.405).
    contact_distance_m : float
        Distance 2b between the two wheel-rail contact points, m (1.067, Japanese narrow gauge).
    axle_spacing_m : float
        Bogie wheelbase S0, m (2.25).
    conicity : float
        Effective conicity lambda, dimensionless (1/40).

    Returns
    -------
    float
        Wavelength L_h, m.
    """
    if min(rolling_radius_m, contact_distance_m, conicity) <= 0 or axle_spacing_m < 0:
        raise ValueError("hunting parameters must be positive")
    b = contact_distance_m / 2.0
    return 2.0 * math.pi * math.sqrt(b * rolling_radius_m / conicity
                                     * (1.0 + (axle_spacing_m / (2.0 * b)) ** 2))


def hunting_frequency_hz(speed_mps, **kwargs):
    """Hunting frequency at a speed: ``v / L_h``.

    Parameters
    ----------
    speed_mps : float or ndarray
        Speed, m/s.
    **kwargs
        Passed to :func:`hunting_wavelength_m`.

    Returns
    -------
    float or ndarray
        Frequency, Hz.
    """
    return speed_mps / hunting_wavelength_m(**kwargs)
