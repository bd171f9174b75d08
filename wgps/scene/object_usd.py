"""Writing an object USD file in the object-file convention (see ``wgps scenes objects``): the
``/Object`` rigid body with its mass, description and physics material, and its ``/Object/geom``
collider. Used by ``wgps scenes`` (the catalogue) and :mod:`wgps.scene.parts_gen` (generated parts).
"""

from __future__ import annotations

import numpy as np
from pxr import Gf, Usd, UsdGeom, UsdPhysics, UsdShade, Vt


def new_object_stage(description: str, mass: float) -> tuple[Usd.Stage, Usd.Prim]:
    """Create an in-memory stage with the ``/Object`` rigid body and its physics material.

    The caller exports the layer at the end instead of editing an existing file,
    so stale opinions from a previous run can never survive.
    """
    stage = Usd.Stage.CreateInMemory()
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    UsdPhysics.SetStageKilogramsPerUnit(stage, 1.0)

    obj = UsdGeom.Xform.Define(stage, "/Object").GetPrim()
    stage.SetDefaultPrim(obj)
    UsdPhysics.RigidBodyAPI.Apply(obj)
    # Explicit mass: density-derived masses of these shapes range from grams (printed part)
    # to ~0.17 kg (steel nut); the grasp benchmarks want comparable payloads instead.
    UsdPhysics.MassAPI.Apply(obj).CreateMassAttr(float(mass))
    obj.SetCustomDataByKey("wgps:description", description)

    material = UsdShade.Material.Define(stage, "/Object/PhysicsMaterial")
    phys = UsdPhysics.MaterialAPI.Apply(material.GetPrim())
    # High friction, no bounce: grasp outcomes should depend on the grasp, not on slipping
    # or bouncing off the table.
    phys.CreateStaticFrictionAttr(1.0)
    phys.CreateDynamicFrictionAttr(1.0)
    phys.CreateRestitutionAttr(0.0)
    return stage, obj


def finish_geom(stage: Usd.Stage, gprim: UsdGeom.Gprim, color: tuple[float, float, float]) -> None:
    """Give ``gprim`` collision, a display colour and the physics-purpose material binding."""
    prim = gprim.GetPrim()
    UsdPhysics.CollisionAPI.Apply(prim)
    gprim.CreateDisplayColorAttr(Vt.Vec3fArray([Gf.Vec3f(*color)]))
    material = UsdShade.Material(stage.GetPrimAtPath("/Object/PhysicsMaterial"))
    # Newton resolves friction through ComputeBoundMaterial("physics"); an all-purpose binding
    # would also be found, but a physics-purpose one keeps render materials free to change.
    UsdShade.MaterialBindingAPI.Apply(prim).Bind(material, UsdShade.Tokens.weakerThanDescendants, "physics")
    # Author the extent explicitly: the schema fallback extent describes the default radius or
    # size, not ours, and bounding-box queries would otherwise be wrong.
    extent = UsdGeom.Boundable.ComputeExtentFromPlugins(gprim, Usd.TimeCode.Default())
    gprim.CreateExtentAttr(extent)


def define_mesh(stage: Usd.Stage, mesh, color: tuple[float, float, float]) -> UsdGeom.Mesh:
    """Write ``mesh`` as ``/Object/geom`` (triangles, no subdivision, convex-hull collider)."""
    geom = UsdGeom.Mesh.Define(stage, "/Object/geom")
    points = Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(mesh.vertices, dtype=np.float32))
    geom.CreatePointsAttr(points)
    geom.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(len(mesh.faces), 3, dtype=np.int32)))
    geom.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(np.ascontiguousarray(mesh.faces.ravel(), dtype=np.int32)))
    # The meshes are already the final polygonal shape; subdivision would round them off.
    geom.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    finish_geom(stage, geom, color)
    # A convex hull is fast and robust for contact; every object here is grasped from outside,
    # so concavities (the nut's hole, the part's pockets) never carry a finger contact.
    UsdPhysics.MeshCollisionAPI.Apply(geom.GetPrim()).CreateApproximationAttr(UsdPhysics.Tokens.convexHull)
    return geom
