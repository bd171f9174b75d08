"""Baxter's right arm from example-robot-data, with wgps's parallel gripper.

The robot is not copied into the repository: the URDF is found in the installed
``example-robot-data`` package at run time, the right-arm chain is cut out of it, and a
two-finger parallel gripper (wider than Baxter's electric gripper, whose fingertips open
only ~4.8 cm) is appended to the hand as two prismatic joints. The resulting URDF text
(absolute mesh paths, so it no longer depends on the package tree layout) is handed to
``ModelBuilder.add_urdf``.
"""

from __future__ import annotations

import importlib.util
import math
import site
import sys
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from wgps.errors import WgpsError

#: The 7 torque-controlled joints, in state order.
ARM_JOINTS = ("right_s0", "right_s1", "right_e0", "right_e1", "right_w0", "right_w1", "right_w2")
#: The gripper's two finger joints (opening per finger [m], 0 = closed).
FINGER_JOINTS = ("right_finger_l", "right_finger_r")
#: Links kept from the URDF: the arm chain from its mount down to the gripper base.
_KEPT_LINKS = (
    "right_arm_mount",
    "right_upper_shoulder",
    "right_lower_shoulder",
    "right_upper_elbow",
    "right_upper_elbow_visual",
    "right_lower_elbow",
    "right_upper_forearm",
    "right_upper_forearm_visual",
    "right_lower_forearm",
    "right_wrist",
    "right_hand_link",
    "right_gripper_base_link",
)
#: Body that carries the gripper after fixed joints are collapsed.
HAND_BODY = "right_wrist"
ROBOT_URI_SCHEME = "example-robot-data://"


def find_package_urdf(uri: str) -> Path:
    """Resolve ``example-robot-data://robots/<name>/urdf/<file>.urdf`` to the installed file."""
    if not uri.startswith(ROBOT_URI_SCHEME):
        path = Path(uri)
        if not path.is_file():
            raise WgpsError(f"robot URDF not found: {uri}")
        return path
    spec = importlib.util.find_spec("example_robot_data") or importlib.util.find_spec("cmeel")
    roots = []
    if spec is not None and spec.origin:
        roots.append(Path(spec.origin).parent.parent)
    roots += [Path(p) for p in site.getsitepackages() + [site.getusersitepackages()] + sys.path]
    rel = uri[len(ROBOT_URI_SCHEME) :]
    for root in roots:
        candidate = root / "cmeel.prefix" / "share" / "example-robot-data" / rel
        if candidate.is_file():
            return candidate
    raise WgpsError(
        f"robot reference {uri!r} does not resolve: is the package example-robot-data installed "
        "(pip install example-robot-data)?"
    )


@dataclass(frozen=True)
class GripperGeometry:
    """The parallel gripper added at Baxter's right hand (all lengths in metres)."""

    stroke: float = 0.055
    """Maximum travel of each finger's root; see :attr:`max_opening` for the fingertips."""
    finger_length: float = 0.08
    """Finger length along the approach axis."""
    finger_width: float = 0.035
    """Finger width across the approach axis and the closing direction."""
    finger_thickness: float = 0.012
    """Finger thickness along the closing direction."""
    finger_mass: float = 0.05
    """Mass of each finger [kg]."""
    mount_offset: float = 0.03
    """Distance from the gripper base frame to the fingers' root along the approach axis."""
    effort: float = 20.0
    """Finger actuator force limit [N]."""
    pad_tilt: float = 0.0
    """Inward tilt of each finger [rad] (a V-jaw): the squeeze then also pushes a round object up,
    which Featherstone's purely viscous friction cannot do on its own (docs/world.md)."""

    @property
    def tip_inset(self) -> float:
        """How much closer together the fingertips are than the finger roots, per finger [m]."""
        return self.finger_length * math.sin(self.pad_tilt)

    @property
    def max_opening(self) -> float:
        """Widest gap between the fingertips [m]."""
        return 2.0 * (self.stroke - self.tip_inset)

    @property
    def tool_offset(self) -> float:
        """Distance from the gripper base frame to the grasp centre (20 mm above the fingertips)."""
        return self.mount_offset + self.finger_length - 0.02


def _origin(xyz=(0.0, 0.0, 0.0), rpy=(0.0, 0.0, 0.0)) -> ET.Element:
    return ET.Element("origin", xyz=" ".join(f"{v:.6g}" for v in xyz), rpy=" ".join(f"{v:.6g}" for v in rpy))


def _finger_link(name: str, side: float, g: GripperGeometry) -> ET.Element:
    link = ET.Element("link", name=name)
    tilt = side * g.pad_tilt  # about the gripper x axis, tips towards the jaw's centre plane
    y, z = side * g.finger_thickness / 2.0, g.finger_length / 2.0
    centre = (0.0, math.cos(tilt) * y - math.sin(tilt) * z, math.sin(tilt) * y + math.cos(tilt) * z)
    size = f"{g.finger_width} {g.finger_thickness} {g.finger_length}"
    for tag in ("visual", "collision"):
        el = ET.SubElement(link, tag)
        el.append(_origin(centre, (tilt, 0.0, 0.0)))
        ET.SubElement(ET.SubElement(el, "geometry"), "box", size=size)
        if tag == "visual":
            mat = ET.SubElement(el, "material", name="finger_grey")
            ET.SubElement(mat, "color", rgba="0.25 0.25 0.28 1")
    inertial = ET.SubElement(link, "inertial")
    inertial.append(_origin(centre))
    ET.SubElement(inertial, "mass", value=str(g.finger_mass))
    a, b, c = g.finger_width, g.finger_thickness, g.finger_length
    m = g.finger_mass
    ET.SubElement(
        inertial,
        "inertia",
        ixx=f"{m * (b * b + c * c) / 12:.6g}",
        iyy=f"{m * (a * a + c * c) / 12:.6g}",
        izz=f"{m * (a * a + b * b) / 12:.6g}",
        ixy="0",
        ixz="0",
        iyz="0",
    )
    return link


def _finger_joint(name: str, child: str, side: float, g: GripperGeometry) -> ET.Element:
    joint = ET.Element("joint", name=name, type="prismatic")
    joint.append(_origin((0.0, 0.0, g.mount_offset)))
    ET.SubElement(joint, "parent", link="right_gripper_base_link")
    ET.SubElement(joint, "child", link=child)
    ET.SubElement(joint, "axis", xyz=f"0 {side:g} 0")
    ET.SubElement(joint, "limit", lower="0", upper=f"{g.stroke}", effort=f"{g.effort}", velocity="0.5")
    return joint


def _rpy_matrix(rpy) -> np.ndarray:
    r, p, y = rpy
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def joint_transform(joint: ET.Element) -> np.ndarray:
    """[4, 4] the fixed transform of a URDF ``<joint>`` element's origin (xyz, rpy)."""
    origin = joint.find("origin")
    xyz = [float(v) for v in origin.get("xyz", "0 0 0").split()] if origin is not None else [0.0] * 3
    rpy = [float(v) for v in origin.get("rpy", "0 0 0").split()] if origin is not None else [0.0] * 3
    t = np.eye(4)
    t[:3, :3] = _rpy_matrix(rpy)
    t[:3, 3] = xyz
    return t


@dataclass
class RobotDescription:
    """The arm's URDF text plus the fixed transform of its mount in Baxter's base frame."""

    urdf_xml: str
    mount_in_base: np.ndarray
    """[4, 4] transform, Baxter's base frame -> right_arm_mount frame."""
    gripper_base_in_hand: np.ndarray
    """[4, 4] transform, right_wrist body frame -> gripper base frame (fixed joints of the URDF)."""
    gripper: GripperGeometry


def build_right_arm_urdf(urdf_path: Path, gripper: GripperGeometry) -> RobotDescription:
    """Cut the right arm out of Baxter's URDF and append the parallel gripper."""
    try:
        root = ET.parse(urdf_path).getroot()
    except (ET.ParseError, OSError) as exc:
        raise WgpsError(f"cannot read robot URDF {urdf_path}: {exc}") from None
    package_root = urdf_path
    while package_root.name != "example-robot-data" and package_root != package_root.parent:
        package_root = package_root.parent

    links = {link.get("name"): link for link in root.findall("link")}
    joints = root.findall("joint")
    missing = [n for n in _KEPT_LINKS if n not in links]
    if missing:
        raise WgpsError(f"{urdf_path} is not Baxter's URDF: links {missing} are missing")

    out = ET.Element("robot", name="baxter_right_arm")
    for name in _KEPT_LINKS:
        link = links[name]
        for mesh in link.iter("mesh"):
            fn = mesh.get("filename", "")
            if fn.startswith("package://example-robot-data/"):
                mesh.set("filename", str(package_root / fn[len("package://example-robot-data/") :]))
        out.append(link)
    mount = None
    for joint in joints:
        parent = joint.find("parent").get("link")
        child = joint.find("child").get("link")
        if child == "right_arm_mount":
            mount = joint
        if parent in _KEPT_LINKS and child in _KEPT_LINKS:
            out.append(joint)
    if mount is None:
        raise WgpsError(f"{urdf_path}: no joint places right_arm_mount")
    by_child = {j.find("child").get("link"): j for j in joints}
    gripper_base_in_hand = joint_transform(by_child["right_hand_link"]) @ joint_transform(
        by_child["right_gripper_base_link"]
    )

    for name, side in ((FINGER_JOINTS[0], 1.0), (FINGER_JOINTS[1], -1.0)):
        out.append(_finger_link(name + "_link", side, gripper))
        out.append(_finger_joint(name, name + "_link", side, gripper))
    return RobotDescription(ET.tostring(out, encoding="unicode"), joint_transform(mount), gripper_base_in_hand, gripper)
