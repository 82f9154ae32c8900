"""Pure converters between ROS messages and numpy / robopocket_ros core types.

One module per message family: ``<x>_to_msg`` and, where the frame contract does not
decode it, ``<x>_from_msg``. They keep no state and do no I/O; input that cannot be
converted raises :class:`AdapterError` or the core type's own error (``GeometryError``,
``CameraModelError``, ``EventError``), with a message that says what is wrong. The messages
of a phone frame (pose, gripper, joints, extras, JPEG, camera info, tracking, verdicts) are
decoded by the frame contract's ``*_of`` functions (:mod:`robopocket_ros.wire.decode`),
which the nodes and the dataset reader share; there is no second name for them here.
"""
