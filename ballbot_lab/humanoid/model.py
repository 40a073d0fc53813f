"""The humanoid ballbot as the engine sees it: the compiled MJCF plus the sensors that measure damage.

Sensors are added here, not in the XML, one set per body that owns a geom, so that no body that can
touch the floor goes unmeasured (a policy landing on an unmeasured body would look harmless):
- a contact sensor, the body as the first party and the floor as the second, `reduce="netforce"`,
  `data="force"`: the net floor force in the world frame, reported as minus the force on the body;
- `framelinacc` at the body's centre of mass (world frame, gravity offset included, removed below);
- `framepos` and `framelinvel` of the upper trunk's centre of mass (the "lying on the ground" rule).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import mujoco
import numpy as np

from ballbot_lab.humanoid import constants as C
from ballbot_lab.humanoid.spec import PhysicsSpec

# mjsSensor.intprm of <contact data="force" reduce="netforce" num="1">, as the XML compiler writes it.
_CONTACT_FORCE_NETFORCE = (2, 3, 1)


@dataclass(frozen=True)
class FallModel:
    """A compiled model with the index arrays the engine reads every step."""

    model: mujoco.MjModel
    body_names: tuple[str, ...]
    """Measured bodies (every body owning a geom), in model order."""
    body_ids: np.ndarray
    body_mass: np.ndarray
    ball_index: int
    """Position of the ball in `body_names`."""
    trunk_index: int
    """Position of the upper trunk in `body_names` (its height decides 'on the ground')."""
    force_slice: slice
    acc_slice: slice
    trunk_pos_slice: slice
    trunk_vel_slice: slice
    """Upper-trunk centre of mass position and velocity, world frame."""
    arm_qpos_adr: np.ndarray
    arm_dof_adr: np.ndarray
    arm_actuator_ids: np.ndarray
    root_qpos_adr: int
    root_dof_adr: int
    ball_offset: np.ndarray
    """Ball centre relative to the root body frame at qpos0 (the pivot of the initial tilt)."""

    @property
    def nbody(self) -> int:
        return len(self.body_names)

    @property
    def gravity(self) -> np.ndarray:
        return np.array(self.model.opt.gravity)


def build_spec(physics: PhysicsSpec) -> mujoco.MjSpec:
    """The MJCF with damage sensors added, the timestep and the contact softness set.

    Every geom gets solref = (contact_timeconst, contact_dampratio): the only contacts are robot-floor
    ones, and with the same solref on both geoms MuJoCo's mixing leaves it unchanged.
    """
    spec = mujoco.MjSpec.from_file(str(C.model_path()))
    spec.option.timestep = physics.timestep
    for geom in spec.geoms:
        geom.solref = [physics.contact_timeconst, physics.contact_dampratio]
    probe = spec.compile()
    bodies = [probe.body(i).name for i in range(1, probe.nbody) if probe.body_geomnum[i] > 0]
    for name in bodies:
        spec.add_sensor(
            name=f"floor_force/{name}",
            type=mujoco.mjtSensor.mjSENS_CONTACT,
            objtype=mujoco.mjtObj.mjOBJ_BODY,
            objname=name,
            reftype=mujoco.mjtObj.mjOBJ_GEOM,
            refname=C.FLOOR_GEOM,
            intprm=list(_CONTACT_FORCE_NETFORCE) + [0] * (mujoco.mjNSENS - 3),
        )
    for name in bodies:
        spec.add_sensor(
            name=f"com_acc/{name}",
            type=mujoco.mjtSensor.mjSENS_FRAMELINACC,
            objtype=mujoco.mjtObj.mjOBJ_BODY,
            objname=name,
        )
    spec.add_sensor(
        name="trunk_com_pos",
        type=mujoco.mjtSensor.mjSENS_FRAMEPOS,
        objtype=mujoco.mjtObj.mjOBJ_BODY,
        objname=C.TRUNK_BODY,
    )
    spec.add_sensor(
        name="trunk_com_vel",
        type=mujoco.mjtSensor.mjSENS_FRAMELINVEL,
        objtype=mujoco.mjtObj.mjOBJ_BODY,
        objname=C.TRUNK_BODY,
    )
    return spec


@lru_cache(maxsize=8)
def load_fall_model(physics: PhysicsSpec) -> FallModel:
    """Compile the humanoid with `physics` (cached per process: compiling costs ~0.1 s)."""
    model = build_spec(physics).compile()
    names = tuple(model.body(i).name for i in range(1, model.nbody) if model.body_geomnum[i] > 0)
    nb = len(names)
    ids = np.array([model.body(n).id for n in names])
    first = model.sensor(f"floor_force/{names[0]}").adr[0]
    arm_joints = [model.joint(j) for j in C.ARM_JOINTS]
    root = model.joint(C.ROOT_JOINT)
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    root_body = model.body(C.ROOT_BODY).id
    ball_world = data.xpos[model.body(C.BALL_BODY).id]
    ball_offset = data.xmat[root_body].reshape(3, 3).T @ (ball_world - data.xpos[root_body])
    return FallModel(
        model=model,
        body_names=names,
        body_ids=ids,
        body_mass=model.body_mass[ids].copy(),
        ball_index=names.index(C.BALL_BODY),
        trunk_index=names.index(C.TRUNK_BODY),
        force_slice=slice(first, first + 3 * nb),
        acc_slice=slice(first + 3 * nb, first + 6 * nb),
        trunk_pos_slice=slice(first + 6 * nb, first + 6 * nb + 3),
        trunk_vel_slice=slice(first + 6 * nb + 3, first + 6 * nb + 6),
        arm_qpos_adr=np.array([j.qposadr[0] for j in arm_joints]),
        arm_dof_adr=np.array([j.dofadr[0] for j in arm_joints]),
        arm_actuator_ids=np.array([model.actuator(a).id for a in C.ARM_ACTUATORS]),
        root_qpos_adr=int(root.qposadr[0]),
        root_dof_adr=int(root.dofadr[0]),
        ball_offset=ball_offset,
    )
