"""Pure converters between ROS messages and numpy / robopocket_ros core types.

One module per message family, each a pair of functions ``<x>_to_msg`` / ``<x>_from_msg``.
They keep no state and do no I/O; input that cannot be converted raises
:class:`AdapterError` (a ``ValueError``) or the core type's own ``ValueError`` subclass
(``GeometryError``, ``CameraModelError``, ``EventError``), with a message that says what is
wrong.
"""


class AdapterError(ValueError):
    """A value or message that cannot be converted: says which field is wrong and why."""
