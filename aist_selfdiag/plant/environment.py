"""The space environment along the orbit: geomagnetic field, air density, sun, shadow.

Tabulated once per run along the Keplerian orbit (the position does not depend on the
attitude), at ``step_s`` intervals, and interpolated linearly in between:
- geomagnetic field: IGRF from ``ppigrf`` (geocentric form), rotated from ECEF to ECI;
- total mass density: NRLMSIS 2.1 from ``pymsis`` at the geodetic point, with the stated
  solar flux and geomagnetic index (no space-weather download);
- the air's velocity relative to the spacecraft's body: the orbital velocity minus the
  atmosphere's co-rotation with the Earth;
- the unit vector to the sun (the Astronomical Almanac's low-precision formula, about
  0.01 deg) and a cylindrical Earth shadow.
ECI is the frame of the orbit (equator and equinox of the epoch); ECEF follows from it by
the Greenwich mean sidereal time. Units SI: T, kg/m^3, m/s.

``ppigrf`` loads pandas, so the table is built in a short child process
(``python -m aist_selfdiag.plant.environment``) and the dynamics node loads the result.
The table depends only on the inputs ``table_key`` hashes (the orbit, the epoch, the
duration, the step, the solar and geomagnetic indices, this module and the two models'
versions), so a campaign builds it once for all its runs (``run_all.py
--environment-cache``).
"""

from __future__ import annotations

import hashlib
import json
import math
import sys
from dataclasses import dataclass
from datetime import datetime, timedelta, timezone
from pathlib import Path

import numpy as np

from aist_selfdiag.common.orbit import EARTH_RADIUS, CircularOrbit, parse_epoch

EARTH_RATE = 7.2921150e-5          # rad/s, sidereal rotation
WGS84_F = 1.0 / 298.257223563      # flattening
AU = 1.495978707e11                # m


@dataclass(frozen=True)
class EnvironmentTable:
    """The environment at times t_s (N,); see the module doc for frames and units."""

    t_s: np.ndarray                # (N,) s from the epoch
    b_eci_t: np.ndarray            # (N, 3) geomagnetic field, T, ECI
    density_kg_m3: np.ndarray      # (N,) total mass density
    v_air_eci_m_s: np.ndarray      # (N, 3) velocity of the air relative to the spacecraft
    sun_eci: np.ndarray            # (N, 3) unit vector to the sun
    lit: np.ndarray                # (N,) 1 in sunlight, 0 in the Earth's shadow

    def at(self, t: float) -> tuple[np.ndarray, float, np.ndarray, np.ndarray, float]:
        """(B_eci, density, v_air_eci, sun_eci, lit) at t (s), linearly interpolated."""
        ts = self.t_s
        k = min(max(int((t - ts[0]) / (ts[1] - ts[0])), 0), len(ts) - 2)
        f = (t - ts[k]) / (ts[k + 1] - ts[k])
        g = 1.0 - f
        return (g * self.b_eci_t[k] + f * self.b_eci_t[k + 1],
                g * self.density_kg_m3[k] + f * self.density_kg_m3[k + 1],
                g * self.v_air_eci_m_s[k] + f * self.v_air_eci_m_s[k + 1],
                g * self.sun_eci[k] + f * self.sun_eci[k + 1],
                g * self.lit[k] + f * self.lit[k + 1])

    def save(self, path: str | Path) -> None:
        np.savez(path, t_s=self.t_s, b_eci_t=self.b_eci_t, density_kg_m3=self.density_kg_m3,
                 v_air_eci_m_s=self.v_air_eci_m_s, sun_eci=self.sun_eci, lit=self.lit)

    @classmethod
    def load(cls, path: str | Path) -> EnvironmentTable:
        with np.load(path) as z:
            return cls(**{k: z[k] for k in z.files})


def gmst_rad(epoch: datetime, t_s: np.ndarray) -> np.ndarray:
    """Greenwich mean sidereal angle (rad) at epoch + t_s (IAU 1982, linear in time)."""
    j2000 = datetime(2000, 1, 1, 12, tzinfo=timezone.utc)
    d = (epoch - j2000).total_seconds() / 86400.0 + np.asarray(t_s, dtype=float) / 86400.0
    return np.mod(math.radians(280.46061837) + math.radians(360.98564736629) * d, 2 * math.pi)


def sun_unit_eci(epoch: datetime, t_s: np.ndarray) -> np.ndarray:
    """Unit vectors (N, 3) from the Earth to the sun, ECI of the epoch (low precision)."""
    j2000 = datetime(2000, 1, 1, 12, tzinfo=timezone.utc)
    n = (epoch - j2000).total_seconds() / 86400.0 + np.asarray(t_s, dtype=float) / 86400.0
    mean_lon = np.radians(280.460 + 0.9856474 * n)
    anomaly = np.radians(357.528 + 0.9856003 * n)
    ecl_lon = mean_lon + np.radians(1.915) * np.sin(anomaly) + np.radians(0.020) * np.sin(
        2 * anomaly)
    obliquity = np.radians(23.439 - 4.0e-7 * n)
    return np.column_stack([np.cos(ecl_lon), np.cos(obliquity) * np.sin(ecl_lon),
                            np.sin(obliquity) * np.sin(ecl_lon)])


def geodetic(r_ecef: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(latitude deg, longitude deg, height km) of ECEF points (N, 3) m, WGS-84 (Bowring)."""
    a = EARTH_RADIUS
    b = a * (1.0 - WGS84_F)
    e2 = 1.0 - (b / a) ** 2
    ep2 = (a / b) ** 2 - 1.0
    x, y, z = r_ecef.T
    p = np.hypot(x, y)
    th = np.arctan2(z * a, p * b)
    lat = np.arctan2(z + ep2 * b * np.sin(th) ** 3, p - e2 * a * np.cos(th) ** 3)
    n = a / np.sqrt(1.0 - e2 * np.sin(lat) ** 2)
    h = p / np.cos(lat) - n
    return np.degrees(lat), np.degrees(np.arctan2(y, x)), h / 1000.0


def _rot_z(angle: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate vectors v (N, 3) about z by angle (N,) rad."""
    c, s = np.cos(angle), np.sin(angle)
    return np.column_stack([c * v[:, 0] - s * v[:, 1], s * v[:, 0] + c * v[:, 1], v[:, 2]])


def tabulate(orbit: CircularOrbit, epoch: datetime, duration_s: float, step_s: float,
             f107_sfu: float, ap: float) -> EnvironmentTable:
    """The environment along the orbit from t = 0 to duration_s (one step beyond)."""
    import ppigrf
    import pymsis

    n = int(math.ceil(duration_s / step_s)) + 2
    t = np.arange(n) * float(step_s)
    r_eci, v_eci = orbit.states_eci(t)
    theta = gmst_rad(epoch, t)
    r_ecef = _rot_z(-theta, r_eci)
    # Geomagnetic field in geocentric spherical components (nT) -> ECEF -> ECI.
    rr = np.linalg.norm(r_ecef, axis=1)
    colat = np.degrees(np.arccos(r_ecef[:, 2] / rr))
    lon = np.degrees(np.arctan2(r_ecef[:, 1], r_ecef[:, 0]))
    date = (epoch + timedelta(seconds=float(duration_s) / 2.0)).replace(tzinfo=None)
    br, bth, bph = (np.asarray(c, dtype=float).reshape(-1) for c in
                    ppigrf.igrf_gc(rr / 1000.0, colat, lon, date))
    th, ph = np.radians(colat), np.radians(lon)
    e_r = np.column_stack([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)])
    e_th = np.column_stack([np.cos(th) * np.cos(ph), np.cos(th) * np.sin(ph), -np.sin(th)])
    e_ph = np.column_stack([-np.sin(ph), np.cos(ph), np.zeros_like(ph)])
    b_ecef = 1e-9 * (br[:, None] * e_r + bth[:, None] * e_th + bph[:, None] * e_ph)
    b_eci = _rot_z(theta, b_ecef)
    # Density at the geodetic point.
    lat_d, lon_d, h_km = geodetic(r_ecef)
    dates = np.array([np.datetime64(epoch.replace(tzinfo=None)) + np.timedelta64(
        int(round(x * 1e3)), 'ms') for x in t])
    rho = np.asarray(pymsis.calculate(
        dates, lon_d, lat_d, h_km, f107s=np.full(n, f107_sfu), f107as=np.full(n, f107_sfu),
        aps=np.full((n, 7), ap)), dtype=float).reshape(n, -1)[:, 0]
    # Air co-rotating with the Earth, seen from the spacecraft.
    omega = np.array([0.0, 0.0, EARTH_RATE])
    v_air = np.cross(omega, r_eci) - v_eci
    # Sun and cylindrical shadow.
    sun = sun_unit_eci(epoch, t)
    along = np.einsum('ij,ij->i', r_eci, sun)
    perp = np.linalg.norm(r_eci - along[:, None] * sun, axis=1)
    lit = ((along > 0.0) | (perp > EARTH_RADIUS)).astype(float)
    return EnvironmentTable(t_s=t, b_eci_t=b_eci, density_kg_m3=rho, v_air_eci_m_s=v_air,
                            sun_eci=sun, lit=lit)


TABLE_INPUTS = ('orbit.altitude_m', 'orbit.inclination_deg', 'orbit.raan_deg',
                'orbit.arg_latitude0_deg', 'orbit.epoch_utc', 'truth.environment.table_step_s',
                'truth.environment.f107_sfu', 'truth.environment.ap')


def table_key(params: dict, duration_s: float) -> str:
    """A hex digest of everything the table of a run depends on: the parameters that
    ``main`` passes to ``tabulate``, the duration, this module's source and the versions
    of ppigrf and pymsis (read without importing them). Two runs with the same key have
    the same table."""
    from importlib.metadata import PackageNotFoundError, version

    def installed(name: str) -> str:
        try:
            return version(name)
        except PackageNotFoundError:
            return ''

    doc = {'inputs': {k: params[k] for k in TABLE_INPUTS}, 'duration_s': float(duration_s),
           'source': hashlib.sha256(Path(__file__).read_bytes()).hexdigest(),
           'ppigrf': installed('ppigrf'), 'pymsis': installed('pymsis')}
    return hashlib.sha256(json.dumps(doc, sort_keys=True, default=str).encode()).hexdigest()


USAGE = 'usage: python -m aist_selfdiag.plant.environment PARAMS_YAML DURATION_S OUT_NPZ'


def main(argv: list[str] | None = None) -> int:
    """Tabulate the environment of a run (see the module doc) into an .npz file."""
    from aist_selfdiag.runtime.config import orbit_params, read_params_file

    args = sys.argv[1:] if argv is None else argv
    if len(args) != 3:
        print(USAGE, file=sys.stderr)
        return 2
    p = read_params_file(args[0])
    table = tabulate(orbit_params(p), parse_epoch(p['orbit.epoch_utc']), float(args[1]),
                     float(p['truth.environment.table_step_s']),
                     float(p['truth.environment.f107_sfu']), float(p['truth.environment.ap']))
    table.save(args[2])
    return 0


if __name__ == '__main__':
    sys.exit(main())
