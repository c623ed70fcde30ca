"""Bending stiffness of the backbone sections from Table II (tube sizes, Ni-Ti modulus).

Shared by the simulator's energy model and the controller's compliance feed-forward: it is a
design parameter of the robot (like the tube diameters it comes from), not the kinematics the
simulator is there to check.
"""

from __future__ import annotations

import math

import numpy as np

from ppcm_gui.core.config import Config


def bending_stiffness_nmm2(config: Config) -> np.ndarray:
    """EI per section [N mm^2]: the concentric Ni-Ti tubes it holds plus the disk springs.

    The proximal section holds tubes 1, 2 and 3, the middle 2 and 3, the distal only tube 3.
    """
    e_n_mm2 = config.backbone.youngs_modulus_gpa * 1e3
    tube_i = np.array(
        [
            math.pi / 64.0 * (sec.tube_outer_diameter_mm**4 - sec.tube_inner_diameter_mm**4)
            for sec in config.sections
        ]
    )
    summed = np.array([tube_i.sum(), tube_i[1:].sum(), tube_i[2]])
    result: np.ndarray = e_n_mm2 * summed + config.backbone.spring_bending_stiffness_nmm2
    return result
