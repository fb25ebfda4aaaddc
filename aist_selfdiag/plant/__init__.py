"""The plant: the simulated world, which alone knows the truth (DESIGN 4a). Rigid-body
dynamics and wheels, disturbances, the sensors as built, their faults, the dispersions
that draw a run's truth, and synthetic test data. The on-board software imports nothing
from here."""
