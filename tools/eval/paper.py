"""The paper's published numbers (Jin et al., ICRA 2019, Tables I-III), to print beside ours.

Errors are pixels in the 580x580 image, measured by hand in the paper; "-" there is None here.
"""

from __future__ import annotations

# Table I: task -> (training minutes, successes of 10, mean error, std error)
TABLE_I: dict[str, tuple[float, int, float | None, float | None]] = {
    "stack_blocks": (7.6, 7, 6.3, 2.2),
    "plug_in": (9.8, 6, 6.3, 1.6),
    "screw_driver": (13.3, 0, None, None),
    "plug_in_6dof": (11.84, 0, None, None),
}

# Table II (stack_blocks): variation -> (average steps, successes of 10, mean error, std error)
TABLE_II: dict[str, tuple[int, int, float, float]] = {
    "change_target1": (23, 5, 7.6, 3.8),
    "change_target2": (22, 2, 2.0, 0.3),
    "background1": (45, 4, 9.7, 2.6),
    "background2": (24, 9, 6.6, 4.0),
    "object_occlusion": (26, 7, 12.1, 2.2),
    "target_occlusion": (36, 6, 9.0, 4.2),
    "change_illumination": (30, 6, 7.5, 1.8),
}

# Table III (plug_in): number of demos -> (training minutes, successes of 10, mean error, std error)
TABLE_III: dict[int, tuple[float, int, float, float]] = {
    1: (2.0, 1, 10.8, 0.0),
    5: (5.0, 2, 16.3, 0.5),
    11: (9.8, 6, 6.3, 1.6),
}
