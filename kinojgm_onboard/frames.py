"""ENU world / FLU body inside the software <-> NED world / FRD body on the MAVLink wire.

Only the link layers (the service's link/ and the SITL's MAVLink endpoint) call these.
Vectors have shape (..., 3), quaternions (..., 4) in w, x, y, z order.
"""

from __future__ import annotations

import numpy as np

from kinojgm_onboard.rotation import quat_mul, quat_normalize

# q_NED_ENU: a 180 deg turn about (x + y)/sqrt(2): (e, n, u) -> (n, e, -u).
_Q_NED_ENU = np.array([0.0, np.sqrt(0.5), np.sqrt(0.5), 0.0])
# q_FLU_FRD: a 180 deg turn about body x: (f, r, d) -> (f, -r, -d).
_Q_FLU_FRD = np.array([0.0, 1.0, 0.0, 0.0])


def enu_to_ned(v_enu: np.ndarray) -> np.ndarray:
    """World vector (position, velocity, acceleration) ENU -> NED."""
    v = np.asarray(v_enu, float)
    return np.stack([v[..., 1], v[..., 0], -v[..., 2]], axis=-1)


def ned_to_enu(v_ned: np.ndarray) -> np.ndarray:
    """World vector NED -> ENU (the map is its own inverse)."""
    return enu_to_ned(v_ned)


def flu_to_frd(v_flu: np.ndarray) -> np.ndarray:
    """Body vector (rates, specific force) FLU -> FRD."""
    v = np.asarray(v_flu, float)
    return np.stack([v[..., 0], -v[..., 1], -v[..., 2]], axis=-1)


def frd_to_flu(v_frd: np.ndarray) -> np.ndarray:
    """Body vector FRD -> FLU (the map is its own inverse)."""
    return flu_to_frd(v_frd)


def q_enu_flu_to_ned_frd(q_WB_enu_flu: np.ndarray) -> np.ndarray:
    """Attitude q_ENU_FLU -> q_NED_FRD = q_NED_ENU (x) q_ENU_FLU (x) q_FLU_FRD."""
    return quat_normalize(quat_mul(quat_mul(_Q_NED_ENU, q_WB_enu_flu), _Q_FLU_FRD))


def q_ned_frd_to_enu_flu(q_WB_ned_frd: np.ndarray) -> np.ndarray:
    """Attitude q_NED_FRD -> q_ENU_FLU (both fixed turns are their own inverses)."""
    return quat_normalize(quat_mul(quat_mul(_Q_NED_ENU, q_WB_ned_frd), _Q_FLU_FRD))


EARTH_RADIUS_M = 6_378_137.0      # WGS84's equatorial radius


def geodetic_offset_enu(lat_deg: float, lon_deg: float, alt_m: float, ref_lat_deg: float,
                        ref_lon_deg: float, ref_alt_m: float) -> np.ndarray:
    """East, north, up (3,) of a point from a reference point nearby, on the local tangent
    plane (equirectangular at the reference latitude: within 2 cm over a 1 km mission
    area; goals from a ground station, not navigation)."""
    north = np.radians(lat_deg - ref_lat_deg) * EARTH_RADIUS_M
    east = np.radians(lon_deg - ref_lon_deg) * EARTH_RADIUS_M * np.cos(np.radians(ref_lat_deg))
    return np.array([east, north, alt_m - ref_alt_m])
