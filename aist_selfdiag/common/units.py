"""Unit conversions: the project works in SI on the wire (rad, rad/s, s); reports add
degrees, deg/h, arcsec and deg/sqrt(h)."""

from __future__ import annotations

import math

DEG = math.pi / 180.0            # rad per degree
RAD2DEG = 180.0 / math.pi        # degrees per rad
ARCSEC = DEG / 3600.0            # rad per arcsec
DEG_H = DEG / 3600.0             # rad/s per deg/h
DEG_RT_H = DEG / 60.0            # rad/sqrt(s) per deg/sqrt(h)
