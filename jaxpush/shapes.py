"""Object shapes: counter-clockwise simple polygons in metres, in the object frame.

A :class:`Shape` holds its vertices ``(V, 2)`` (float64, m) as a differentiable pytree
leaf and its name as static metadata, so it can be passed straight into ``jax.jit``,
``jax.vmap`` and ``jax.grad``. Geometry queries are pure ``jnp``:

* :attr:`Shape.area` (m^2), :attr:`Shape.centroid` ``(2,)`` (m);
* :attr:`Shape.pressure_constant` (m): the uniform-pressure limit-surface constant
  ``c = m_max / f_max = (1/A) ∫ ||r - centroid|| dA``, computed exactly;
* :meth:`Shape.closest_point`, :meth:`Shape.signed_distance` (negative inside),
  :meth:`Shape.contains`, :meth:`Shape.outward_normal`; each takes query points ``p`` of
  shape ``(..., 2)`` (m, object frame) and broadcasts over the leading axes, so callers need
  not ``vmap`` (they may: a single ``(2,)`` point works too).

Built-in shapes (the MIT pushing dataset objects) come from ``jaxpush/data/shapes.json``
via :func:`get` / :func:`names`.
"""

from __future__ import annotations

import functools
import importlib.resources
import json

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from jaxpush._tracing import is_concrete
from jaxpush.geometry import safe_norm

__all__ = ["Shape", "get", "names", "ellipse", "rectangle", "polygon", "crossing_edges"]

# ellip2 in the paper is 105 x 130.9 mm; get("ellip2") builds it analytically instead.
ELLIP2_SEMI_AXES = (0.0525, 0.06545)
ELLIP2_VERTICES = 128


def _shoelace(v):
    """Signed area (m^2) of vertices ``v (V, 2)``; positive for counter-clockwise."""
    x, y = v[:, 0], v[:, 1]
    xn, yn = jnp.roll(x, -1), jnp.roll(y, -1)
    return 0.5 * jnp.sum(x * yn - xn * y)


def _fan_integral(p1, p2):
    """Signed ``∫ ||r|| dA`` over the triangles ``(0, p1, p2)``; ``p1, p2 (E, 2)`` in m -> ``(E,)`` m^3.

    In polar coordinates about the origin the edge line lies at distance ``h`` and a ray at
    angle ``φ`` from its foot meets it at ``r = h / cos φ``, so the triangle integral is
    ``∫ h^3 / (3 cos^3 φ) dφ = (h^3 / 6) [sec φ tan φ + ln(sec φ + tan φ)]``. With the
    along-edge coordinate ``s = h tan φ`` of an endpoint and its radius ``ρ = h sec φ``::

        ∫_T ||r|| dA = (1/6) [h s ρ + h^3 asinh(s / h)]  evaluated from endpoint 1 to 2,

    where ``h^3 asinh(s/h) = h^3 sgn(s) (ln(|s| + ρ) - ln h)`` is used to avoid cancellation
    and the division by ``h``. The sign is that of ``p1 × p2`` (orientation), so summing over
    the polygon edges integrates over the polygon even if the origin lies outside it or on an
    edge line (``h = 0`` triangles contribute exactly 0).
    """
    e = p2 - p1
    cross = p1[:, 0] * p2[:, 1] - p1[:, 1] * p2[:, 0]
    nondeg = cross != 0.0
    length = jnp.where(nondeg, jnp.sqrt(jnp.where(nondeg, jnp.sum(e * e, -1), 1.0)), 1.0)
    d = e / length[:, None]
    h_signed = cross / length  # sign(cross) * h
    h = jnp.where(nondeg, jnp.abs(h_signed), 1.0)
    s1, s2 = jnp.sum(p1 * d, -1), jnp.sum(p2 * d, -1)
    r1 = jnp.where(nondeg, safe_norm(p1), 1.0)
    r2 = jnp.where(nondeg, safe_norm(p2), 1.0)
    # h^2 [asinh(s2/h) - asinh(s1/h)], stable for small h.
    log_term = (
        jnp.sign(s2) * jnp.log(jnp.abs(s2) + r2)
        - jnp.sign(s1) * jnp.log(jnp.abs(s1) + r1)
        - (jnp.sign(s2) - jnp.sign(s1)) * jnp.log(h)
    )
    val = h_signed * (s2 * r2 - s1 * r1 + h * h * log_term) / 6.0
    return jnp.where(nondeg, val, 0.0)


class Shape(eqx.Module):
    """A counter-clockwise simple polygon in the object frame.

    Fields:
        vertices: ``(V, 2)`` float64 array of vertex positions (m), counter-clockwise;
            a differentiable pytree leaf.
        name: static label (not traced).

    Construction ``Shape(vertices, name="polygon")`` validates concrete input: shape
    ``(V, 2)`` with ``V >= 3``, finite values and non-zero area, raising ``ValueError``
    otherwise. A clockwise polygon is silently reordered (vertex order reversed) to
    counter-clockwise. Traced vertices (construction inside ``jit``/``vmap``) are only
    shape-checked and must already be counter-clockwise. Pytree flattening/unflattening
    (``jit``, ``vmap``, ``tree_map``) does not call the constructor, so it never validates
    tracers. Simplicity (no self-intersections) is assumed, not checked here
    (:func:`crossing_edges` finds a crossing; the MCAP reader and writer refuse one).
    """

    vertices: jax.Array
    name: str = eqx.field(static=True)

    def __init__(self, vertices, name: str = "polygon"):
        v = jnp.asarray(vertices, dtype=jnp.float64)
        if v.ndim != 2 or v.shape[1] != 2 or v.shape[0] < 3:
            raise ValueError(f"Shape {name!r}: vertices must have shape (V, 2) with V >= 3, got {v.shape}")
        if is_concrete(v):
            vn = np.asarray(v)
            if not np.all(np.isfinite(vn)):
                raise ValueError(f"Shape {name!r}: vertices must be finite, got NaN/inf")
            area = 0.5 * float(np.sum(vn[:, 0] * np.roll(vn[:, 1], -1) - np.roll(vn[:, 0], -1) * vn[:, 1]))
            scale = float(np.max(np.abs(vn - vn.mean(0))))
            if scale == 0.0 or not abs(area) > 1e-12 * scale * scale:
                raise ValueError(f"Shape {name!r}: polygon has zero area (degenerate or collinear vertices)")
            if area < 0.0:
                v = jnp.asarray(vn[::-1])  # clockwise -> counter-clockwise
        self.vertices = v
        self.name = str(name)

    # ------------------------------------------------------------------ integrals
    @property
    def area(self) -> jax.Array:
        """Area ``()`` in m^2 (positive for the counter-clockwise vertices)."""
        return _area(self.vertices)

    @property
    def centroid(self) -> jax.Array:
        """Area centroid ``(2,)`` in m, object frame."""
        return _centroid(self.vertices)

    @property
    def pressure_constant(self) -> jax.Array:
        """Uniform-pressure limit-surface constant ``c = m_max / f_max`` ``()`` in m.

        ``c = (1/A) ∫ ||r - centroid|| dA``, the mean distance of the area from the centroid,
        computed exactly by a fan of signed triangles from the centroid (see ``_fan_integral``).
        """
        return _pressure_constant(self.vertices)

    # ------------------------------------------------------------------ queries
    def closest_point(self, p) -> jax.Array:
        """Closest boundary point ``(..., 2)`` (m) to query points ``p (..., 2)`` (m, object frame).

        Each edge's clamped projection is computed (vectorised), the nearest edge is chosen by
        ``argmin`` and its projection returned, so gradients w.r.t. ``p`` and the vertices flow
        through the chosen edge (differentiable almost everywhere).
        """
        return _queries(self.vertices, jnp.asarray(p))["closest"]

    def contains(self, p) -> jax.Array:
        """Boolean ``(...)``: whether ``p (..., 2)`` lies inside (crossing parity; no gradient).

        Valid for non-convex polygons; points exactly on the boundary may go either way.
        """
        return _queries(self.vertices, jnp.asarray(p))["inside"]

    def signed_distance(self, p) -> jax.Array:
        """Signed distance ``(...)`` (m) from ``p (..., 2)`` to the boundary; negative inside.

        Magnitude ``||p - closest_point(p)||`` (safe norm: finite, zero gradient exactly on the
        boundary); sign from :meth:`contains`, so non-convex polygons are handled.
        """
        return _queries(self.vertices, jnp.asarray(p))["signed_distance"]

    def outward_normal(self, p) -> jax.Array:
        """Unit outward normal ``(..., 2)`` associated with query points ``p (..., 2)``.

        Off the boundary this is the gradient of :meth:`signed_distance`,
        ``±(p - q) / ||p - q||`` with ``q`` the closest point; within 1e-12 m of the boundary it
        is the outward normal of the nearest edge (at a vertex: the lower-index edge's).
        """
        return _queries(self.vertices, jnp.asarray(p))["normal"]


# ---------------------------------------------------------------------- kernels
# Pure functions of the vertices (V, 2) and query points (..., 2). The public entry points are
# jitted so that eager calls compile once per input shape rather than once per primitive;
# inside an outer jit/vmap/grad they are inlined and unused outputs are dropped.
@jax.jit
def _area(v):
    return _shoelace(v)


@jax.jit
def _centroid(v):
    vn = jnp.roll(v, -1, axis=0)
    cross = v[:, 0] * vn[:, 1] - vn[:, 0] * v[:, 1]
    return jnp.sum((v + vn) * cross[:, None], axis=0) / (3.0 * jnp.sum(cross))


@jax.jit
def _pressure_constant(v):
    r = v - _centroid(v)
    return jnp.sum(_fan_integral(r, jnp.roll(r, -1, axis=0))) / _shoelace(v)


def _nearest_edge(v, p):
    """Closest boundary point ``(..., 2)`` and nearest edge index ``(...)`` for ``p (..., 2)``.

    The edge is chosen on values only (no derivatives flow through the E candidate
    projections), then the projection onto that edge is recomputed differentiably: the
    same gradient almost everywhere, at the cost of one edge instead of E under autodiff.
    """
    vs, ps = jax.lax.stop_gradient(v), jax.lax.stop_gradient(p)
    es = jnp.roll(vs, -1, axis=0) - vs  # (E, 2), edge i runs from vertex i to i + 1
    ee = jnp.sum(es * es, -1)
    ee_ok = ee > 0.0  # a repeated vertex gives a zero-length edge: project onto its start
    rel = ps[..., None, :] - vs  # (..., E, 2)
    t = jnp.clip(jnp.sum(rel * es, -1) / jnp.where(ee_ok, ee, 1.0), 0.0, 1.0) * ee_ok  # (..., E)
    d2 = jnp.sum((rel - t[..., None] * es) ** 2, -1)
    idx = jnp.argmin(d2, axis=-1)
    # select with a one-hot mask rather than a gather: it fuses with the rest on the CPU
    chosen = (jnp.arange(v.shape[0]) == idx[..., None]).astype(v.dtype)[..., None]  # (..., E, 1)
    start = jnp.sum(chosen * v, axis=-2)
    edge = jnp.sum(chosen * (jnp.roll(v, -1, axis=0) - v), axis=-2)
    length2 = jnp.sum(edge * edge, -1)
    ok = length2 > 0.0
    t = jnp.clip(jnp.sum((p - start) * edge, -1) / jnp.where(ok, length2, 1.0), 0.0, 1.0) * ok
    return start + t[..., None] * edge, idx


def point_in_polygon(v, p):
    """Crossing-parity point-in-polygon test ``(...)`` bool; no gradient flows through it.

    Edge i (from vertex i, vector e) counts when it straddles the horizontal through p and
    crosses it to the right of p: ``p_x < x_i + (p_y − y_i)·e_x/e_y``, tested without the
    division as ``(e × (p − v_i))·e_y > 0``.
    """
    v = jax.lax.stop_gradient(v)
    p = jax.lax.stop_gradient(p)
    x0, y0 = v[:, 0], v[:, 1]
    ex, ey = jnp.roll(x0, -1) - x0, jnp.roll(y0, -1) - y0
    px, py = p[..., 0, None], p[..., 1, None]
    straddle = (y0 > py) != (y0 + ey > py)
    cross = ex * (py - y0) - ey * (px - x0)
    return jnp.sum(straddle & (cross * ey > 0.0), axis=-1) % 2 == 1


@jax.jit
def _queries(v, p):
    """All point queries at once (one compilation per input shape serves every method)."""
    q, idx = _nearest_edge(v, p)
    inside = point_in_polygon(v, p)
    diff = p - q
    dist = safe_norm(diff)
    e = (jnp.roll(v, -1, axis=0) - v)[idx]
    e_len = safe_norm(e)
    edge_n = jnp.stack([e[..., 1], -e[..., 0]], -1) / jnp.where(e_len > 0.0, e_len, 1.0)[..., None]
    far = dist > 1e-12
    sign = jnp.where(inside, -1.0, 1.0)
    radial = sign[..., None] * diff / jnp.where(far, dist, 1.0)[..., None]
    return {
        "closest": q,
        "inside": inside,
        "signed_distance": sign * dist,
        "normal": jnp.where(far[..., None], radial, edge_n),
    }


# ---------------------------------------------------------------------- simplicity
def _orientation(a, b, c) -> np.ndarray:
    """Twice the signed area (m^2) of the triangles ``(a, b, c)``, each ``(..., 2)``: > 0 when
    ``c`` lies left of ``a -> b``."""
    return (b[..., 0] - a[..., 0]) * (c[..., 1] - a[..., 1]) - (b[..., 1] - a[..., 1]) * (c[..., 0] - a[..., 0])


def crossing_edges(vertices) -> tuple[int, int] | None:
    """The first pair ``(i, j)``, ``i < j``, of non-adjacent edges of the closed polygon
    ``vertices`` (V, 2) (m; edge ``i`` runs from vertex ``i`` to ``i + 1``) that cross or
    touch, or None for a simple polygon. Concrete input only (NumPy, float64)."""
    v = np.asarray(vertices, np.float64)
    V = len(v)
    i, j = np.triu_indices(V, k=2)
    keep = ~((i == 0) & (j == V - 1))  # the last edge meets the first at vertex 0
    i, j = i[keep], j[keep]
    a, b, c, d = v[i], v[(i + 1) % V], v[j], v[(j + 1) % V]
    straddle = ((_orientation(a, b, c) * _orientation(a, b, d) <= 0)
                & (_orientation(c, d, a) * _orientation(c, d, b) <= 0))
    boxes = np.all((np.minimum(a, b) <= np.maximum(c, d)) & (np.minimum(c, d) <= np.maximum(a, b)), axis=-1)
    hits = np.flatnonzero(straddle & boxes)
    return None if hits.size == 0 else (int(i[hits[0]]), int(j[hits[0]]))


# ---------------------------------------------------------------------- builders
def polygon(vertices, name: str = "polygon") -> Shape:
    """Shape from vertices ``(V, 2)`` in m (either winding; clockwise is reordered)."""
    return Shape(vertices, name)


def rectangle(width: float, height: float, name: str = "rectangle") -> Shape:
    """Axis-aligned rectangle centred at the origin; ``width`` along x, ``height`` along y (m)."""
    w, h = 0.5 * width, 0.5 * height
    return Shape(jnp.array([[w, h], [-w, h], [-w, -h], [w, -h]]), name)


def ellipse(a: float, b: float, n: int = 128, name: str = "ellipse") -> Shape:
    """Inscribed ``n``-gon of the ellipse with semi-axes ``a`` (x) and ``b`` (y), in m, centred."""
    t = 2.0 * np.pi * np.arange(n) / n
    return Shape(jnp.stack([a * np.cos(t), b * np.sin(t)], -1), name)


# ---------------------------------------------------------------------- built-ins
@functools.lru_cache(maxsize=None)
def _polygons() -> dict:
    text = importlib.resources.files("jaxpush").joinpath("data/shapes.json").read_text()
    return json.loads(text)["polygons"]


def same_vertices(a, b, atol: float = 1e-9) -> bool:
    """Whether two vertex lists ``a``, ``b`` (E, 2) (m) are the same polygon, in order, to ``atol`` (m)."""
    va, vb = np.asarray(a), np.asarray(b)
    return va.shape == vb.shape and bool(np.allclose(va, vb, rtol=0.0, atol=atol))


def names() -> tuple[str, ...]:
    """Names of the built-in shapes, sorted."""
    return tuple(sorted(_polygons()))


@functools.lru_cache(maxsize=None)
def get(name: str) -> Shape:
    """Built-in shape by name (cached; shapes are immutable).

    ``"ellip2"`` is the exception: instead of the 64-gon in the data file it returns a dense
    analytic ellipse (semi-axes 52.5 x 65.45 mm, 128 vertices), since the paper's ellip2 is
    105 x 130.9 mm and the dense polygon keeps closest points and normals nearly smooth.
    Unknown names raise ``KeyError`` listing the known names.
    """
    polys = _polygons()
    if name not in polys:
        raise KeyError(f"unknown shape {name!r}; known shapes: {', '.join(names())}")
    if name == "ellip2":
        return ellipse(*ELLIP2_SEMI_AXES, n=ELLIP2_VERTICES, name=name)
    return Shape(np.asarray(polys[name], dtype=np.float64), name)
