"""Primitive approximations of an object mesh: a cylinder, a box and a sphere, and which fits best.

Each primitive is the smallest of its kind enclosing the mesh. Cylinders and boxes are fitted
twice, upright (axis along the mesh's z, the table normal for an object at rest: minimum enclosing
circle of the footprint, or its bounding rectangle across the narrowest width) and free (trimesh's
minimum bounding cylinder, minimum-volume oriented box); the free variant is kept only if its error
is below ``UPRIGHT_PREFERENCE`` times the upright one's, because the grasp is top-down on an object
resting on the table. The fit error is the symmetric mean surface distance [m] between the mesh and
the primitive, from points sampled on both surfaces: a box gets ~0 on a box, a cylinder on a
cylinder, and a duck whichever hugs it best.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import trimesh
from scipy.spatial import cKDTree

KINDS = ("cylinder", "box", "sphere")
#: A free-axis cylinder or box replaces the upright one only below this fraction of its error.
UPRIGHT_PREFERENCE = 0.5
#: Surface points sampled per shape for the fit error.
SURFACE_SAMPLES = 3000


@dataclass
class PrimitiveFit:
    """One primitive fitted to a mesh, in the mesh's frame."""

    kind: str
    """"cylinder", "box" or "sphere"."""
    pose: np.ndarray
    """[4, 4] the primitive's frame in the mesh frame (a cylinder's axis is its z)."""
    size: dict = field(default_factory=dict)
    """cylinder: radius, height; box: extents [3] (along the pose's x, y, z); sphere: radius [m]."""
    error: float = float("inf")
    """Symmetric mean surface distance between mesh and primitive [m]."""

    def mesh(self) -> trimesh.Trimesh:
        """The primitive as a mesh in the object frame."""
        if self.kind == "cylinder":
            m = trimesh.creation.cylinder(radius=self.size["radius"], height=self.size["height"], sections=64)
        elif self.kind == "box":
            m = trimesh.creation.box(extents=self.size["extents"])
        else:
            m = trimesh.creation.icosphere(subdivisions=3, radius=self.size["radius"])
        m.apply_transform(self.pose)
        return m

    def describe(self) -> str:
        if self.kind == "cylinder":
            axis = self.pose[:3, 2]
            r, h = 100 * self.size["radius"], 100 * self.size["height"]
            dims = f"r {r:.1f} cm, h {h:.1f} cm, axis ({axis[0]:+.2f}, {axis[1]:+.2f}, {axis[2]:+.2f})"
        elif self.kind == "box":
            dims = "extents " + " x ".join(f"{100 * e:.1f}" for e in self.size["extents"]) + " cm"
        else:
            dims = f"r {100 * self.size['radius']:.1f} cm"
        return f"{self.kind} ({dims}), surface distance {1000 * self.error:.1f} mm"


def _surface_distance(a: trimesh.Trimesh, b: trimesh.Trimesh, seed: int = 0) -> float:
    pa, _ = trimesh.sample.sample_surface(a, SURFACE_SAMPLES, seed=seed)
    pb, _ = trimesh.sample.sample_surface(b, SURFACE_SAMPLES, seed=seed + 1)
    d_ab, _ = cKDTree(pb).query(pa)
    d_ba, _ = cKDTree(pa).query(pb)
    return float(0.5 * (d_ab.mean() + d_ba.mean()))


def _upright_cylinder(points: np.ndarray) -> PrimitiveFit:
    centre, radius = trimesh.nsphere.minimum_nsphere(points[:, :2])
    lo, hi = points[:, 2].min(), points[:, 2].max()
    pose = np.eye(4)
    pose[:3, 3] = [centre[0], centre[1], 0.5 * (lo + hi)]
    return PrimitiveFit("cylinder", pose, {"radius": float(radius), "height": float(hi - lo)})


def _upright_box(points: np.ndarray, samples: int = 180) -> PrimitiveFit:
    """The footprint's bounding rectangle across its narrowest width (for a box: across a face pair)."""
    angles = np.linspace(0.0, np.pi, samples, endpoint=False)
    proj = points[:, :2] @ np.stack([np.cos(angles), np.sin(angles)])  # [P, A]
    widths = proj.max(axis=0) - proj.min(axis=0)
    # Round-off makes symmetric footprints prefer arbitrary angles: the first within 0.1 mm of the best.
    a = angles[int(np.flatnonzero(widths <= widths.min() + 1e-4)[0])]
    u, v = np.array([np.cos(a), np.sin(a)]), np.array([-np.sin(a), np.cos(a)])
    pu, pv = points[:, :2] @ u, points[:, :2] @ v
    lo, hi = points[:, 2].min(), points[:, 2].max()
    pose = np.eye(4)
    pose[:2, 0], pose[:2, 1] = u, v
    pose[:2, 3] = u * 0.5 * (pu.max() + pu.min()) + v * 0.5 * (pv.max() + pv.min())
    pose[2, 3] = 0.5 * (lo + hi)
    return PrimitiveFit(
        "box", pose, {"extents": np.array([pu.max() - pu.min(), pv.max() - pv.min(), hi - lo], dtype=float)}
    )


def fit_primitives(mesh: trimesh.Trimesh) -> list[PrimitiveFit]:
    """The best enclosing cylinder, box and sphere of ``mesh``, best (smallest surface distance) first."""
    hull = mesh.convex_hull
    points = hull.vertices
    cyl = trimesh.bounds.minimum_cylinder(hull)
    to_origin, extents = trimesh.bounds.oriented_bounds(hull)
    centre, radius = trimesh.nsphere.minimum_nsphere(points)
    sphere_pose = np.eye(4)
    sphere_pose[:3, 3] = centre
    candidates = [
        _upright_cylinder(points),
        PrimitiveFit(
            "cylinder",
            np.asarray(cyl["transform"], dtype=float),
            {"radius": float(cyl["radius"]), "height": float(cyl["height"])},
        ),
        _upright_box(points),
        PrimitiveFit("box", np.linalg.inv(to_origin), {"extents": np.asarray(extents, dtype=float)}),
        PrimitiveFit("sphere", sphere_pose, {"radius": float(radius)}),
    ]
    best: dict[str, PrimitiveFit] = {}
    for f in candidates:  # each kind's upright variant comes first
        f.error = _surface_distance(mesh, f.mesh())
        if f.kind not in best or f.error < UPRIGHT_PREFERENCE * best[f.kind].error:
            best[f.kind] = f
    return sorted(best.values(), key=lambda f: f.error)
