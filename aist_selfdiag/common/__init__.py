"""Shared by both sides of the knowledge boundary: conventions, units, nominal geometry,
orbit geometry and slew kinematics. Nothing here knows the plant's truth."""
