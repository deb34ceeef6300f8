"""The camera every synthetic frame is rendered with (LINEMOD's) and how depth is stored."""

from __future__ import annotations

import numpy as np

WIDTH, HEIGHT = 640, 480
FX, FY, CX, CY = 572.4114, 573.57043, 325.2611, 242.04899
K_LINEMOD = np.array([[FX, 0.0, CX], [0.0, FY, CY], [0.0, 0.0, 1.0]])
DEPTH_SCALE = 0.1  # millimetres per stored depth unit
