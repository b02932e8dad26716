"""One grasp executed in PyBullet (DIRECT mode, CPU): approach, close, lift, hold, shake.

The world: a static table plane (z = 0, table frame), the object's convex hull at its true pose
with its mass and friction (:mod:`affordgrasp.evaluation.sim.objects`), and the floating Franka
hand (:mod:`affordgrasp.evaluation.sim.hand`). Every grasp runs in a freshly reset world, so a
result does not depend on the grasps before it.

The trial
---------
1. *Settle*: the object rests on the table for ``settle_s``; its pose then is its start pose.
2. *Approach* (kinematic): the open hand is swept from the pre-grasp pose, ``pregrasp_m``
   back along the approach, to the grasp pose in steps of ``sweep_step_m``. A hand that
   penetrates the table or the object by more than ``collision_tolerance_m`` on the way (or at
   the grasp pose itself) makes the grasp *infeasible*: it is reported apart, not as a failure
   of the physics.
3. *Close*: both fingers are driven closed under a force limit of ``finger_force_n`` each
   (the Franka hand holds 70 N continuously) for ``close_s``.
4. *Lift* ``lift_m`` (10 cm) in ``lift_s``, *hold* ``hold_s`` (the object's tilt is measured
   then), *shake* ``shake_amplitude_m`` at ``shake_hz`` along the table's x then y axis for
   ``shake_s``, and rest again for ``settle_s``.
5. *Held* when the object ends at least ``min_lift_m`` above its start and within
   ``held_distance_m`` of both fingers.
"""

from __future__ import annotations

import atexit
import contextlib
import functools
import logging
import os
import sys
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation

from affordgrasp.errors import InputError
from affordgrasp.geometry.hand import HandProfile, load_hand
from affordgrasp.evaluation.sim.hand import FINGER_LINKS, franka_hand_urdf, palm_from_hand, palm_pose
from affordgrasp.evaluation.sim.objects import SimObject

__all__ = ["QUATERNION_TOLERANCE", "STATUSES", "GraspOutcome", "SimGrasp", "SimOptions", "check_grasp",
           "execute_grasp"]

logger = logging.getLogger(__name__)

#: A grasp's quaternion may differ from unit norm by at most this.
QUATERNION_TOLERANCE = 1e-6
#: Outcomes of a trial.
STATUSES = ("held", "dropped", "infeasible", "error")


@dataclass(frozen=True)
class SimOptions:
    """Settings of a trial (see the module docstring); seconds, metres, newtons."""

    time_step_s: float = 1.0 / 240.0
    solver_iterations: int = 100
    settle_s: float = 0.25
    pregrasp_m: float = 0.10
    sweep_step_m: float = 0.005
    collision_tolerance_m: float = 0.003
    finger_force_n: float = 35.0
    finger_speed_m_s: float = 0.1
    close_s: float = 0.6
    lift_m: float = 0.10
    lift_s: float = 1.0
    hold_s: float = 0.5
    shake_amplitude_m: float = 0.02
    shake_hz: float = 2.0
    shake_s: float = 1.0
    min_lift_m: float = 0.05
    held_distance_m: float = 0.005
    hand_force_n: float = 1000.0

    def __post_init__(self) -> None:
        positive = ("time_step_s", "pregrasp_m", "sweep_step_m", "finger_force_n", "finger_speed_m_s", "close_s",
                    "lift_m", "lift_s", "held_distance_m", "hand_force_n")
        for name in positive:
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise InputError(f"expected {name} > 0, got {value!r}")
        for name in ("settle_s", "hold_s", "shake_amplitude_m", "shake_hz", "shake_s", "collision_tolerance_m"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0):
                raise InputError(f"expected {name} >= 0, got {value!r}")
        if not (isinstance(self.solver_iterations, int) and self.solver_iterations >= 1):
            raise InputError(f"expected solver_iterations as a positive integer, got {self.solver_iterations!r}")
        if not 0 < self.min_lift_m <= self.lift_m:
            raise InputError(f"expected 0 < min_lift_m <= lift_m, got {self.min_lift_m} and {self.lift_m}")


@dataclass(frozen=True, eq=False)
class SimGrasp:
    """A grasp to execute, table frame.

    Attributes
    ----------
    position_m
        (3,) the palm centre, metres (the product's ``GraspPose.position_m``).
    quaternion_xyzw
        (4,) the product's hand axes (x closing, z approach), x y z w.
    method
        Which method proposed it (``"after"``, ``"before"``, ``"random"``, ...).
    rank
        1 for the method's best grasp.
    feasible
        The product's own feasibility flag (None for methods that have none).
    width_m
        The width the method expects between the fingers, metres, or None.
    """

    position_m: NDArray[np.float64]
    quaternion_xyzw: NDArray[np.float64]
    method: str
    rank: int
    feasible: bool | None = None
    width_m: float | None = None


@dataclass(frozen=True, eq=False)
class GraspOutcome:
    """What happened to one grasp.

    Attributes
    ----------
    status
        ``"held"``, ``"dropped"``, ``"infeasible"`` (the approach collides) or ``"error"``
        (the grasp or the object could not be simulated; ``reason`` says why).
    reason
        One line (empty when held).
    lifted_m
        The object's rise at the end, metres (None when not executed).
    tilt_deg
        The object's tilt from its start pose after lift and hold, degrees (None when not executed).
    finger_points_m
        (p, 3) the finger links' collision vertices once closed, expressed where they would
        be on the object standing at its start pose (table frame), or None.
    contact_both
        Whether both fingers touched the object once closed.
    """

    status: str
    reason: str = ""
    lifted_m: float | None = None
    tilt_deg: float | None = None
    finger_points_m: NDArray[np.float64] | None = field(default=None, repr=False)
    contact_both: bool | None = None

    @property
    def held(self) -> bool:
        return self.status == "held"


def check_grasp(position_m: ArrayLike, quaternion_xyzw: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """``(position, rotation)`` of a grasp: (3,) metres and the (3, 3) hand axes.

    Raises
    ------
    InputError
        Non-finite values, wrong sizes, or a quaternion whose norm is not 1 (within
        :data:`QUATERNION_TOLERANCE`).
    """
    position = np.asarray(position_m, dtype=np.float64)
    quaternion = np.asarray(quaternion_xyzw, dtype=np.float64)
    if position.shape != (3,) or not np.all(np.isfinite(position)):
        raise InputError(f"expected the grasp position as 3 finite numbers, got {position.tolist()}")
    if quaternion.shape != (4,) or not np.all(np.isfinite(quaternion)):
        raise InputError(f"expected the grasp quaternion as 4 finite numbers (x y z w), got {quaternion.tolist()}")
    norm = float(np.linalg.norm(quaternion))
    if abs(norm - 1.0) > QUATERNION_TOLERANCE:
        raise InputError(f"expected a unit quaternion (x y z w), got one of norm {norm:.6g}")
    return position, Rotation.from_quat(quaternion).as_matrix()


@functools.cache
def _finger_mesh_vertices() -> NDArray[np.float64]:
    import pybullet_data
    import trimesh

    path = Path(pybullet_data.getDataPath()) / "franka_panda" / "meshes" / "collision" / "finger.obj"
    vertices = np.asarray(trimesh.load(path, force="mesh").vertices, dtype=np.float64)
    return np.unique(vertices.round(6), axis=0)


@contextlib.contextmanager
def _quiet(descriptor: int) -> Iterator[None]:
    """Silence one of the process's output descriptors (PyBullet's C code prints its build time
    on import and its arguments on connecting, which would corrupt a command's JSON)."""
    (sys.stdout if descriptor == 1 else sys.stderr).flush()
    try:
        saved = os.dup(descriptor)
    except OSError:  # no such descriptor: nothing to protect
        yield
        return
    try:
        with open(os.devnull, "wb") as null:
            os.dup2(null.fileno(), descriptor)
        yield
    finally:
        os.dup2(saved, descriptor)
        os.close(saved)


@functools.cache
def _client() -> Any:
    """The process's PyBullet DIRECT client, connected once; every trial resets it."""
    with _quiet(1), _quiet(2):
        import pybullet
        from pybullet_utils import bullet_client

        client = bullet_client.BulletClient(connection_mode=pybullet.DIRECT)
    atexit.register(_disconnect, client)
    return client


def _disconnect(client: Any) -> None:
    """Disconnect while PyBullet is still loaded (the client's own clean-up at interpreter exit
    runs after the module is gone and prints a traceback)."""
    if client._client >= 0:
        client.disconnect()
        client._client = -1


class _World:
    """One trial's PyBullet world (the process's DIRECT client, reset)."""

    def __init__(self, obj: SimObject, options: SimOptions) -> None:
        self.client = _client()  # first: it imports PyBullet quietly
        import pybullet

        self.pb = pybullet
        self.options = options
        c = self.client
        c.resetSimulation()
        c.setGravity(0.0, 0.0, -9.81)
        c.setTimeStep(options.time_step_s)
        c.setPhysicsEngineParameter(numSolverIterations=options.solver_iterations, deterministicOverlappingPairs=1)
        plane = c.createCollisionShape(pybullet.GEOM_PLANE)
        self.table = c.createMultiBody(baseMass=0.0, baseCollisionShapeIndex=plane)
        c.changeDynamics(self.table, -1, lateralFriction=0.5)
        shape = c.createCollisionShape(pybullet.GEOM_MESH, vertices=obj.hull_vertices_m.tolist())
        self.object = c.createMultiBody(baseMass=obj.mass_kg, baseCollisionShapeIndex=shape,
                                        basePosition=obj.com_m.tolist())
        c.changeDynamics(self.object, -1, lateralFriction=obj.friction, spinningFriction=0.002,
                         rollingFriction=0.0002)
        urdf = franka_hand_urdf()
        self.urdf = urdf
        self.hand = c.loadURDF(str(urdf.path), basePosition=[0.0, 0.0, 5.0], useFixedBase=False)
        names = {c.getJointInfo(self.hand, j)[12].decode(): j for j in range(c.getNumJoints(self.hand))}
        self.fingers = [names[n] for n in FINGER_LINKS]
        # PyBullet places a base by its centre of mass, which the URDF puts ahead of the palm.
        self.palm_to_com = np.array(c.getDynamicsInfo(self.hand, -1)[3])
        self.open_fingers()
        self.constraint: int | None = None

    def close(self) -> None:
        """Nothing to release: the next trial resets the client."""

    def open_fingers(self) -> None:
        for joint in self.fingers:
            self.client.resetJointState(self.hand, joint, self.urdf.max_finger_m)

    def steps(self, seconds: float) -> int:
        return int(round(seconds / self.options.time_step_s))

    def object_pose(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        position, quaternion = self.client.getBasePositionAndOrientation(self.object)
        return np.array(position), Rotation.from_quat(quaternion).as_matrix()

    def penetration_m(self, other: int) -> float:
        """Deepest penetration of the hand into ``other`` (0 without contact), metres."""
        points = self.client.getClosestPoints(self.hand, other, distance=0.0)
        return max((-p[8] for p in points), default=0.0)

    def distance_to_finger_m(self, link: int, within: float) -> float:
        points = self.client.getClosestPoints(self.object, self.hand, distance=within, linkIndexB=link)
        return min((p[8] for p in points), default=np.inf)

    def _com(self, palm_m: NDArray[np.float64], orientation_xyzw: list[float]) -> list[float]:
        return (palm_m + Rotation.from_quat(orientation_xyzw).apply(self.palm_to_com)).tolist()

    def place(self, palm_m: NDArray[np.float64], orientation_xyzw: list[float]) -> None:
        """Put the URDF palm frame at ``palm_m`` with the URDF orientation given."""
        self.client.resetBasePositionAndOrientation(self.hand, self._com(palm_m, orientation_xyzw), orientation_xyzw)

    def hold_at(self, palm_m: NDArray[np.float64], orientation_xyzw: list[float]) -> None:
        """Drive the palm frame towards ``palm_m`` (and the orientation) through the constraint."""
        c = self.client
        com = self._com(palm_m, orientation_xyzw)
        if self.constraint is None:
            self.constraint = c.createConstraint(self.hand, -1, -1, -1, self.pb.JOINT_FIXED, [0, 0, 0], [0, 0, 0],
                                                 com, childFrameOrientation=orientation_xyzw)
        c.changeConstraint(self.constraint, com, orientation_xyzw, maxForce=self.options.hand_force_n)

    def drive_fingers_closed(self) -> None:
        for joint in self.fingers:
            self.client.setJointMotorControl2(self.hand, joint, self.pb.POSITION_CONTROL, targetPosition=0.0,
                                              force=self.options.finger_force_n,
                                              maxVelocity=self.options.finger_speed_m_s)

    def finger_points_m(self) -> NDArray[np.float64]:
        """The finger collision vertices now, table frame."""
        local = _finger_mesh_vertices()
        out = []
        for k, joint in enumerate(self.fingers):
            state = self.client.getLinkState(self.hand, joint, computeForwardKinematics=True)
            position, rotation = np.array(state[4]), Rotation.from_quat(state[5]).as_matrix()
            # The right finger's mesh is turned half a turn about z in the URDF.
            flip = np.diag([-1.0, -1.0, 1.0]) if k == 1 else np.eye(3)
            out.append(local @ (rotation @ flip).T + position)
        return np.concatenate(out)


def _tilt_deg(start: NDArray[np.float64], now: NDArray[np.float64]) -> float:
    """Angle between the object's start vertical and where it points now, degrees."""
    up = now @ start.T @ np.array([0.0, 0.0, 1.0])
    return float(np.degrees(np.arccos(np.clip(up[2], -1.0, 1.0))))


@functools.cache
def _franka_profile() -> HandProfile:
    return load_hand("franka_hand")


def execute_grasp(obj: SimObject, grasp: SimGrasp, options: SimOptions = SimOptions(), *,
                  hand: HandProfile | None = None) -> GraspOutcome:
    """Run one trial (see the module docstring) with the Franka hand placed as ``hand`` (default
    the shipped ``franka_hand`` profile) says; a grasp that cannot be simulated is an
    ``"error"`` outcome naming why, never an exception.

    Raises
    ------
    InputError
        ``hand`` is not a profile of the Franka hand (its ``parent_link`` is another robot's).
    """
    transform = palm_from_hand(_franka_profile() if hand is None else hand)
    try:
        position, rotation = check_grasp(grasp.position_m, grasp.quaternion_xyzw)
    except InputError as exc:
        return GraspOutcome("error", str(exc))
    palm, palm_rotation = palm_pose(position, rotation, transform)
    world = _World(obj, options)
    try:
        return _trial(world, palm, palm_rotation, rotation[:, 2], options)
    finally:
        world.close()


def _trial(world: _World, palm: NDArray[np.float64], palm_rotation: NDArray[np.float64],
           approach: NDArray[np.float64], options: SimOptions) -> GraspOutcome:
    c = world.client
    for _ in range(world.steps(options.settle_s)):
        c.stepSimulation()
    start_position, start_rotation = world.object_pose()
    orientation = Rotation.from_matrix(palm_rotation).as_quat().tolist()
    n = max(int(np.ceil(options.pregrasp_m / options.sweep_step_m)), 1)
    for back in np.linspace(options.pregrasp_m, 0.0, n + 1):
        world.place(palm - back * approach, orientation)
        depth_table = world.penetration_m(world.table)
        depth_object = world.penetration_m(world.object)
        where = "at the grasp pose" if back == 0.0 else f"{1e3 * back:.0f} mm before the grasp pose"
        if depth_table > options.collision_tolerance_m:
            return GraspOutcome("infeasible", f"the open hand hits the table {where} ({1e3 * depth_table:.1f} mm deep)")
        if depth_object > options.collision_tolerance_m:
            return GraspOutcome("infeasible",
                                f"the open hand hits the object {where} ({1e3 * depth_object:.1f} mm deep)")
    world.hold_at(palm, orientation)
    world.drive_fingers_closed()
    for _ in range(world.steps(options.close_s)):
        c.stepSimulation()
    object_position, object_rotation = world.object_pose()
    # The closed fingers as they sit on the object standing at its start pose.
    fingers_now = world.finger_points_m()
    fingers = ((fingers_now - object_position) @ object_rotation) @ start_rotation.T + start_position
    touching = [world.distance_to_finger_m(j, options.held_distance_m) <= options.held_distance_m
                for j in world.fingers]
    up = np.array([0.0, 0.0, 1.0])
    lift_steps = max(world.steps(options.lift_s), 1)
    for k in range(1, lift_steps + 1):
        s = k / lift_steps
        world.hold_at(palm + options.lift_m * (3 * s**2 - 2 * s**3) * up, orientation)
        c.stepSimulation()
    lifted = palm + options.lift_m * up
    for _ in range(world.steps(options.hold_s)):
        c.stepSimulation()
    tilt = _tilt_deg(start_rotation, world.object_pose()[1])
    shake_steps = world.steps(options.shake_s)
    for k in range(shake_steps):
        t = k * options.time_step_s
        axis = np.array([1.0, 0.0, 0.0]) if k < shake_steps // 2 else np.array([0.0, 1.0, 0.0])
        offset = options.shake_amplitude_m * np.sin(2 * np.pi * options.shake_hz * t)
        world.hold_at(lifted + offset * axis, orientation)
        c.stepSimulation()
    world.hold_at(lifted, orientation)
    for _ in range(world.steps(options.settle_s)):
        c.stepSimulation()
    end_position, _ = world.object_pose()
    rise = float(end_position[2] - start_position[2])
    near = [world.distance_to_finger_m(j, options.held_distance_m) <= options.held_distance_m for j in world.fingers]
    common = {"lifted_m": rise, "tilt_deg": tilt, "finger_points_m": fingers, "contact_both": all(touching)}
    if rise >= options.min_lift_m and all(near):
        return GraspOutcome("held", "", **common)
    if not all(touching):
        reason = "the closed fingers do not both touch the object"
    elif rise < options.min_lift_m:
        reason = f"the object rose {1e3 * rise:.0f} mm, below {1e3 * options.min_lift_m:.0f} mm"
    else:
        reason = "the object is no longer between the fingers"
    return GraspOutcome("dropped", reason, **common)
