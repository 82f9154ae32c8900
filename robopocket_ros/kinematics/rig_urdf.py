"""One URDF holding several copies of a robot, each placed in the world: a two-arm rig.

Every link and joint of a copy is renamed ``<prefix><name>`` (``left/link1``,
``left/joint1``); a root link ``world`` holds each copy by a fixed joint
``<prefix>mount`` at the pose given for its root link. Top-level materials are kept once;
other top-level elements (transmissions, simulator tags) are left out.
"""

from __future__ import annotations

import copy
import xml.etree.ElementTree as ET
from collections.abc import Mapping

import numpy as np
import pinocchio as pin

from robopocket_ros.kinematics.errors import KinematicsError
from robopocket_ros.kinematics.model import FloatArray

WORLD_LINK = 'world'
"""The root link of a rig description (the frame the arms' mounts are poses in)."""
MOUNT_JOINT = 'mount'
"""The fixed joint ``<prefix>mount`` from ``world`` to a copy's root link."""


def _root_link(robot: ET.Element) -> str:
    links = [link.get('name', '') for link in robot.iter('link')]
    children = {child.get('link') for joint in robot.iter('joint')
                for child in joint.iter('child')}
    roots = [name for name in links if name not in children]
    if len(roots) != 1:
        raise KinematicsError(f'the robot description needs exactly one root link, has {roots}')
    return roots[0]


def _origin(pose: FloatArray) -> dict[str, str]:
    xyz = ' '.join(f'{v + 0.0:.12g}' for v in pose[:3, 3])
    rpy = ' '.join(f'{v + 0.0:.12g}' for v in pin.rpy.matrixToRpy(pose[:3, :3]))
    return {'xyz': xyz, 'rpy': rpy}


def _renamed(element: ET.Element, prefix: str) -> ET.Element:
    """A copy of a top-level link or joint with its name and its link/joint references
    prefixed."""
    out = copy.deepcopy(element)
    out.set('name', prefix + out.get('name', ''))
    if out.tag == 'joint':
        for tag, key in (('parent', 'link'), ('child', 'link'), ('mimic', 'joint')):
            for ref in out.iter(tag):
                ref.set(key, prefix + ref.get(key, ''))
    return out


def rig_urdf(urdf: str, mounts: Mapping[str, FloatArray], name: str) -> str:
    """The URDF text of a robot named ``name`` with one copy of ``urdf`` per prefix of
    ``mounts``, each copy's root link at its pose (4×4) in ``world``."""
    try:
        robot = ET.fromstring(urdf)
    except ET.ParseError as exc:
        raise KinematicsError(f'the robot description is not XML: {exc}') from exc
    if robot.tag != 'robot':
        raise KinematicsError(f'the robot description is a <{robot.tag}>, not a <robot>')
    root = _root_link(robot)
    out = ET.Element('robot', name=name)
    out.extend(copy.deepcopy(m) for m in robot if m.tag == 'material')
    ET.SubElement(out, 'link', name=WORLD_LINK)
    for prefix, pose in mounts.items():
        out.extend(_renamed(e, prefix) for e in robot if e.tag in ('link', 'joint'))
        mount = ET.SubElement(out, 'joint', name=prefix + MOUNT_JOINT, type='fixed')
        ET.SubElement(mount, 'parent', link=WORLD_LINK)
        ET.SubElement(mount, 'child', link=prefix + root)
        ET.SubElement(mount, 'origin', _origin(np.asarray(pose, dtype=np.float64)))
    ET.indent(out)
    return '<?xml version="1.0"?>\n' + ET.tostring(out, encoding='unicode') + '\n'
