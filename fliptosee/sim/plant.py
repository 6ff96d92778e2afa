"""A Drake scene of one rigid object above a flat table, built for fast drops.

Only the object's convex hull can touch a flat table, so its table contact is
modelled as small spheres at the hull vertices: point contact between spheres
and a half-space is cheap and gives a multi-point support polygon, which
settles cleanly under SAP (see BUILD-NOTES.md for the measurements).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pydrake.geometry import AddContactMaterial, HalfSpace, ProximityProperties, Sphere
from pydrake.math import RigidTransform
from pydrake.multibody.math import SpatialVelocity
from pydrake.multibody.plant import (AddMultibodyPlant, CoulombFriction, MultibodyPlantConfig)
from pydrake.multibody.tree import RigidBody, RotationalInertia, SpatialInertia
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import Diagram, DiagramBuilder

from fliptosee.config import PhysicsConfig
from fliptosee.geometry.objects import RigidObject


@dataclass
class DropScene:
    """Handles to one object-on-table simulation.

    The caller resets the pose through :func:`set_object_pose` and advances ``simulator``.
    """

    diagram: Diagram
    plant: object
    simulator: Simulator
    body: RigidBody
    hull_O: np.ndarray  # (H, 3) contact sphere centres in O (hull vertices).
    config: PhysicsConfig

    @property
    def plant_context(self):
        return self.plant.GetMyMutableContextFromRoot(self.simulator.get_mutable_context())


def make_drop_scene(obj: RigidObject, config: PhysicsConfig = PhysicsConfig()) -> DropScene:
    """Build the plant: a half-space table at z = 0 and ``obj`` as a free body."""
    builder = DiagramBuilder()
    plant = add_table_plant(builder, config)
    body, hull_O = add_drop_body(plant, obj, config)
    plant.Finalize()
    diagram = builder.Build()
    simulator = Simulator(diagram)
    return DropScene(diagram, plant, simulator, body, hull_O, config)


def add_table_plant(builder: DiagramBuilder, config: PhysicsConfig):
    """A discrete point-contact plant (and its scene graph) in ``builder``, with the half-space table."""
    plant, _ = AddMultibodyPlant(
        MultibodyPlantConfig(time_step=config.time_step,
                             discrete_contact_approximation=config.contact_approximation,
                             contact_model="point"),
        builder)
    plant.RegisterCollisionGeometry(plant.world_body(), RigidTransform(), HalfSpace(), "table",
                                    _contact_properties(config))
    return plant


def add_drop_body(plant, obj: RigidObject, config: PhysicsConfig, prefix: str = "") -> tuple[RigidBody, np.ndarray]:
    """``obj`` as a free body whose contact geometry is spheres at its hull vertices.

    Returns:
        The body and the (H, 3) sphere centres in O.  ``prefix`` keeps geometry names
        unique when a plant holds several bodies.
    """
    I = obj.I_SScm_O
    I_SScm_O = RotationalInertia(I[0, 0], I[1, 1], I[2, 2], I[0, 1], I[0, 2], I[1, 2])
    body = plant.AddRigidBody(obj.name, SpatialInertia.MakeFromCentralInertia(obj.mass, np.zeros(3), I_SScm_O))
    hull_O = obj.contact_points_O(config.max_contact_points)
    sphere_props = _contact_properties(config)
    for k, p_OV in enumerate(hull_O):
        plant.RegisterCollisionGeometry(body, RigidTransform(p_OV), Sphere(config.sphere_radius),
                                        f"{prefix}hull_{k}", sphere_props)
    return body, hull_O


def _contact_properties(config: PhysicsConfig) -> ProximityProperties:
    props = ProximityProperties()
    AddContactMaterial(dissipation=config.dissipation, point_stiffness=config.point_stiffness,
                       friction=CoulombFriction(config.friction, config.friction), properties=props)
    return props


def set_object_pose(scene: DropScene, X_WO: RigidTransform) -> None:
    """Reset time to zero and place the object at rest at ``X_WO``."""
    context = scene.simulator.get_mutable_context()
    context.SetTime(0.0)
    plant_context = scene.plant.GetMyMutableContextFromRoot(context)
    scene.plant.SetFreeBodyPose(plant_context, scene.body, X_WO)
    scene.plant.SetFreeBodySpatialVelocity(plant_context, scene.body, SpatialVelocity(np.zeros(6)))
    scene.simulator.Initialize()
