"""Physical constants shared by the domain core (SI units, z axis pointing down).

Owns `GRAVITY` and the third axis `E3`. Must not: import anything beyond numpy.
"""

import numpy as np

GRAVITY = 9.81  # m/s^2, acts along +e3 (z down)
E3 = np.array([0.0, 0.0, 1.0])  # body/world third axis
