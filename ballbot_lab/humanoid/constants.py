"""Every MJCF name used by code, in one place.

The model is ``ballbot_lab/assets/ballbot_humanoid.xml`` (documented in ``docs/model.md``).
Code must refer to bodies, joints and actuators only through the names below, so that a rename
in the XML is a one-file change here and ``tests/test_model.py`` catches any drift between the
two. This module only defines constants: importing it reads no file and loads no MuJoCo.
"""

from __future__ import annotations

import math
import pathlib
from importlib.resources import files

# The model file, inside the package folder ballbot_lab/assets (see model_path()).
MODEL_FILE = "ballbot_humanoid.xml"

# The world's ground plane; the only thing the robot collides with.
FLOOR_GEOM = "floor"

# The floating base (lower trunk / wheel housing) and its free joint. The base frame origin is
# the ball centre, so qpos0 of the root puts the ball exactly on the floor.
ROOT_BODY = "base"
ROOT_JOINT = "root"

# The ball (spherical wheel) on an unpowered, damped ball joint under the trunk.
BALL_BODY = "ball"
BALL_JOINT = "ball_joint"
BALL_GEOM = "ball_geom"  # the ball's single geom (floor contact of the wheel)

# The upper trunk segment (fixed to the base): its height tells "upright" (z 0.60) from
# "lying on the floor" (z ~0.16).
TRUNK_BODY = "torso_upper"

# Every robot body, in model (depth-first XML) order, world excluded. 30 bodies.
BODIES: tuple[str, ...] = (
    "base",
    "ball",
    "wheel_0",
    "wheel_1",
    "wheel_2",
    "torso_lower",
    "torso_upper",
    "neck_yaw",
    "neck_pitch",
    "head",
    "ear_left",
    "ear_right",
    "left_shoulder_link",
    "left_upper_arm_link",
    "left_upper_arm_twist_link",
    "left_forearm_link",
    "left_wrist_1_link",
    "left_wrist_2_link",
    "left_hand",
    "left_fingers",
    "left_thumb",
    "right_shoulder_link",
    "right_upper_arm_link",
    "right_upper_arm_twist_link",
    "right_forearm_link",
    "right_wrist_1_link",
    "right_wrist_2_link",
    "right_hand",
    "right_fingers",
    "right_thumb",
)

ARM_SIDES: tuple[str, ...] = ("left", "right")

# Joint suffixes of one arm, proximal to distal (the thesis's 7 DOF per arm).
_ARM_JOINT_SUFFIXES: tuple[str, ...] = (
    "shoulder_sagittal",
    "shoulder_frontal",
    "shoulder_transversal",
    "elbow",
    "wrist_1",
    "wrist_2",
    "wrist_3",
)

# The 14 controlled joints: left arm then right arm. This is also the actuator order and the
# order of every 14-vector (ctrl, poses, observations of the arms).
ARM_JOINTS: tuple[str, ...] = tuple(f"{side}_{suffix}" for side in ARM_SIDES for suffix in _ARM_JOINT_SUFFIXES)

# One <position> servo per arm joint, same order.
ARM_ACTUATORS: tuple[str, ...] = tuple(f"{j}_act" for j in ARM_JOINTS)

# "All other joints held" (thesis ch. 3): neck and ears, pinned at 0 by equality constraints.
HELD_JOINTS: tuple[str, ...] = (
    "neck_yaw",
    "neck_pitch",
    "neck_roll",
    "ear_left_joint",
    "ear_right_joint",
)

# Hand bodies (useful for pose checks and plotting).
HAND_BODIES: tuple[str, ...] = ("left_hand", "right_hand")

# Named initial arm poses (thesis ch. 3: "both arms along the body, left arm bent, right arm
# bent, and both arms bent"), 14 radians each, order = ARM_JOINTS. The arm joint axes are
# mirrored left/right in the XML, so one arm's values copied to the other arm give the
# geometrically mirrored pose. Shoulder sagittal < 0 raises the arm forward; elbow > 0 flexes.
_SHOULDER_FORWARD = math.radians(-20.0)  # upper arm slightly forward
_ELBOW_BENT = math.radians(90.0)  # forearm roughly horizontal, pointing forward
_ARM_ALONG: tuple[float, ...] = (0.0,) * 7
_ARM_BENT: tuple[float, ...] = (_SHOULDER_FORWARD, 0.0, 0.0, _ELBOW_BENT, 0.0, 0.0, 0.0)

ARM_POSES: dict[str, tuple[float, ...]] = {
    "along": _ARM_ALONG + _ARM_ALONG,
    "left_bent": _ARM_BENT + _ARM_ALONG,
    "right_bent": _ARM_ALONG + _ARM_BENT,
    "both_bent": _ARM_BENT + _ARM_BENT,
}

# Floor to top of head, standing upright (thesis: 115 cm).
ROBOT_HEIGHT = 1.15


def model_path() -> pathlib.Path:
    """Path of the MJCF file, resolved through the installed package."""
    return pathlib.Path(str(files("ballbot_lab") / "assets" / MODEL_FILE))
