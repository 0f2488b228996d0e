"""The direct shear apparatus as rigid polygon bodies of the DEM engine.

Physical frame: metres, x right, y up, origin at the inner bottom-left corner of the
lower half at the start of the test. The shear plane is the horizontal line
``y = lower_depth + gap/2``.

- ``lower_box``: a U-shaped closed polygon (floor and two walls of thickness ``t``) whose
  inside is ``[0, width] x [0, lower_depth]``; prescribed motion (it moves in +x).
- ``upper_box``: an inverted U (two walls joined by a bridge high above the specimen, so
  it is one rigid body as in the apparatus) whose inside is
  ``[0, width] x [lower_depth + gap, top]``; fixed.
- ``plate``: the loading plate, a rectangle ``plate_clearance`` narrower than the box on
  each side; free (x, y and rotation) under its weight and the surcharge.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from dem.errors import DEMError
from dem.model import DISC_BOX, DISC_PLATE, MOTION_FIXED, MOTION_FREE, MOTION_PRESCRIBED, Body

GRAVITY = 9.80665  # m/s^2, standard gravity


@dataclass(frozen=True)
class Apparatus:
    """Dimensions of the shear box and loading plate (all in metres unless stated).

    Attributes
    ----------
    width : float
        Inner width of the box, m.
    lower_depth : float
        Depth of the lower (moving) half, m.
    upper_height : float
        Height of the upper half's walls above the gap, m.
    gap : float
        Vertical gap between the halves, m.
    plate_clearance : float
        Clearance between the plate and each side wall, m.
    plate_thickness : float
        Thickness of the loading plate, m.
    plate_density : float
        Density of the plate, kg/m^3.
    wall_thickness : float
        Thickness of the box walls and floor, m.
    """

    width: float = 0.20
    lower_depth: float = 0.05
    upper_height: float = 0.10
    gap: float = 0.0
    plate_clearance: float = 0.001
    plate_thickness: float = 0.01
    plate_density: float = 2700.0
    wall_thickness: float = 0.01

    def __post_init__(self):
        for name, value in asdict(self).items():
            if not np.isfinite(value) or value < 0 or (value == 0 and name not in ("gap",)):
                raise DEMError(f"apparatus {name} = {value!r} must be finite and > 0 (m)")
        if 2 * self.plate_clearance >= self.width:
            raise DEMError("the plate clearance leaves no plate inside the box; use a smaller clearance")

    @property
    def shear_plane_y(self) -> float:
        """Height of the shear plane, m."""
        return self.lower_depth + 0.5 * self.gap

    @property
    def plate_width(self) -> float:
        """Width of the loading plate, m."""
        return self.width - 2.0 * self.plate_clearance

    @property
    def top(self) -> float:
        """Height of the inner top of the upper half (the bridge), m."""
        return self.lower_depth + self.gap + self.upper_height

    def lower_box(self, velocity_x: float = 0.0) -> Body:
        """The moving lower half (prescribed motion along x)."""
        w, d, t = self.width, self.lower_depth, self.wall_thickness
        outline = [(-t, d), (-t, -t), (w + t, -t), (w + t, d), (w, d), (w, 0.0), (0.0, 0.0), (0.0, d)]
        return Body.from_world(outline, motion=MOTION_PRESCRIBED, velocity=(velocity_x, 0.0),
                               contact_type=DISC_BOX, name="lower_box")

    def upper_box(self) -> Body:
        """The fixed upper half (inverted U)."""
        w, t = self.width, self.wall_thickness
        y0, y1 = self.lower_depth + self.gap, self.top
        outline = [(-t, y0), (0.0, y0), (0.0, y1), (w, y1), (w, y0), (w + t, y0), (w + t, y1 + t), (-t, y1 + t)]
        return Body.from_world(outline, motion=MOTION_FIXED, contact_type=DISC_BOX, name="upper_box")

    def plate(self, bottom_y: float, load: float, slope: float = 0.0) -> Body:
        """The loading plate carrying ``load`` (N/m, downwards).

        Its bottom face lies on the line ``y = bottom_y + slope * (x - width/2)``.
        """
        c, w, h = self.plate_clearance, self.width, self.plate_thickness
        theta = np.arctan(slope)
        up = h * np.array([-np.sin(theta), np.cos(theta)])
        bl = np.array([c, bottom_y + slope * (c - 0.5 * w)])
        br = np.array([w - c, bottom_y + slope * (0.5 * w - c)])
        if max(bl[1], br[1]) + h > self.top:
            raise DEMError(
                f"the specimen reaches y = {max(bl[1], br[1]):.4f} m, too close to the top of the upper box "
                f"({self.top:.4f} m); raise apparatus.upper_height_m"
            )
        outline = [bl, br, br + up, bl + up]
        return Body.from_world(outline, motion=MOTION_FREE, density=self.plate_density, force=(0.0, -load),
                               contact_type=DISC_PLATE, name="plate")

    def resting_plate_line(self, xy_m: np.ndarray, r_m: np.ndarray) -> tuple[float, float]:
        """Where a plate lowered onto the rods comes to rest: ``(bottom_y, slope)``.

        The plate's bottom line ``y = a + b (x - width/2)`` lies above every rod under it
        and its centre is as low as possible (its potential energy is least): a two-variable
        linear programme (iterated for the exact clearance of a tilted line); the plate then
        rests on the rods that span its centre. The tilt is bounded to |slope| <= 0.1.
        """
        from scipy.optimize import linprog

        xy = np.asarray(xy_m, dtype=np.float64)
        r = np.asarray(r_m, dtype=np.float64)
        c, w = self.plate_clearance, self.width
        under = (xy[:, 0] + r > c) & (xy[:, 0] - r < w - c)
        x = xy[under, 0] - 0.5 * w
        a, b = float((xy[under, 1] + r[under]).max()), 0.0
        # a + b x_i >= y_i + r_i sqrt(1 + b^2): linear for a fixed slope factor, so iterate
        for _ in range(4):
            top = xy[under, 1] + r[under] * np.sqrt(1.0 + b * b)
            res = linprog(c=[1.0, 0.0], A_ub=np.column_stack([-np.ones_like(x), -x]), b_ub=-top,
                          bounds=[(None, None), (-0.1, 0.1)], method="highs")
            if not res.success:
                break
            a, b = float(res.x[0]), float(res.x[1])
        # exact clearance of the tilted line from each rod centre
        gap = (a + b * x - xy[under, 1]) / np.sqrt(1.0 + b * b) - r[under]
        a -= min(0.0, float(gap.min())) * np.sqrt(1.0 + b * b)
        return a, b

    def bodies(self, xy_m: np.ndarray, r_m: np.ndarray, load: float) -> list[Body]:
        """``[lower_box, upper_box, plate]`` with the plate resting on the rods."""
        a, b = self.resting_plate_line(xy_m, r_m)
        return [self.lower_box(), self.upper_box(), self.plate(a, load, slope=b)]

    def plate_mass(self) -> float:
        """Plate mass per unit length, kg/m."""
        return self.plate_density * self.plate_width * self.plate_thickness
