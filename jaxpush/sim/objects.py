"""Simulated objects and table surfaces, and the model mismatch between simulator and estimator.

Masses: the paper's rect1 837 g, ellip2 1110 g and butter 1197 g (Table I; stainless steel,
13 mm thick). The other MIT-dataset shapes get rect1's areal density (837 g / 8100 mm² =
0.1033 g/mm², which is 13 mm of steel at 7.95 g/cm³) times their polygon area.

Surfaces: the table's dynamic coefficient of friction, ``docs/design.md`` (abs 0.16,
delrin 0.15, plywood 0.28, pu 0.35).

The estimator uses ``shape.pressure_constant`` (uniform pressure); the simulated object's
*true* constant is ``c_scale`` times that (real pressure distributions are not uniform, and
the design asks for a 10–30 % mismatch), and its true table friction is ``friction_scale``
times the surface's nominal value. The estimator's motion cost is homogeneous in force, so
only ``c`` matters to it; friction sets the force magnitude the fingers feel.
"""

from __future__ import annotations

import dataclasses

from jaxpush.params import MM

PAPER_MASSES = {"rect1": 0.837, "ellip2": 1.110, "butter": 1.197}  # kg
RECT1_AREAL_DENSITY = 0.837 / (90 * MM * 90 * MM)  # kg/m²
SURFACES = {"abs": 0.16, "delrin": 0.15, "plywood": 0.28, "pu": 0.35}


def object_mass(shape) -> float:
    """Mass (kg) of a built-in shape (the paper's, else rect1's areal density times the area)."""
    if shape.name in PAPER_MASSES:
        return PAPER_MASSES[shape.name]
    return float(RECT1_AREAL_DENSITY * float(shape.area))


def surface_friction(surface: str) -> float:
    """Nominal table friction coefficient of a named surface (ValueError for an unknown name)."""
    if surface not in SURFACES:
        raise ValueError(f"unknown surface {surface!r}; known surfaces: {', '.join(sorted(SURFACES))}")
    return SURFACES[surface]


@dataclasses.dataclass(frozen=True)
class ModelSettings:
    """The simulated ("true") physics, which differs from what the estimator assumes.

    - ``c_scale``: true pressure constant = ``c_scale * shape.pressure_constant``.
    - ``friction_scale``: true table friction = ``friction_scale * SURFACES[surface]``.
    - ``mass``: object mass (kg); None takes :func:`object_mass`.
    - ``mu_pusher``: finger–object Coulomb friction coefficient.
    - ``finger_radius`` (m): the cylindrical fingers' radius (paper setup 3.125 mm).
    - ``dt`` (s): physics step, 1–4 ms.
    """

    c_scale: float = 1.15
    friction_scale: float = 1.0
    mass: float | None = None
    mu_pusher: float = 0.25
    finger_radius: float = 3.125 * MM
    dt: float = 0.002

    def validate(self):
        if not 0.5e-3 <= self.dt <= 5e-3:
            raise ValueError(f"dt must be between 0.5 and 5 ms; got {self.dt}")
        for name in ("c_scale", "friction_scale", "finger_radius"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be positive; got {getattr(self, name)}")
        if self.mass is not None and not self.mass > 0:
            raise ValueError(f"mass must be positive; got {self.mass}")
        if not self.mu_pusher >= 0:
            raise ValueError(f"mu_pusher must be >= 0; got {self.mu_pusher}")
