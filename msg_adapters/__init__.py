"""Pure converters between ROS messages and numpy / robopocket_ros core types.

One module per message family, each a pair of functions ``<x>_to_msg`` / ``<x>_from_msg``.
They keep no state and do no I/O; input that cannot be converted raises
:class:`AdapterError` or the core type's own error (``GeometryError``, ``CameraModelError``,
``EventError``), with a message that says what is wrong. The messages of a phone frame are
decoded by the frame contract (:mod:`robopocket_ros.wire.decode`), which the dataset reader
shares; the ``*_from_msg`` functions of those families call it and raise its ``WireError``.
"""

from robopocket_ros.wire.errors import WireError


class AdapterError(WireError):
    """A value or message that cannot be converted: says which field is wrong and why."""
