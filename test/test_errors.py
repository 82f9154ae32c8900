"""One error tree: every exception class of the core and the adapters is a RobopocketError."""

from __future__ import annotations

import importlib
import inspect
import pkgutil

import robopocket_ros
from robopocket_ros.errors import RobopocketError


def _error_classes() -> list[type[BaseException]]:
    found = []
    names = ['robopocket_ros'] + [info.name for info in pkgutil.walk_packages(
        robopocket_ros.__path__, 'robopocket_ros.')]
    for name in names:
        module = importlib.import_module(name)
        found += [c for _, c in inspect.getmembers(module, inspect.isclass)
                  if issubclass(c, BaseException) and c.__module__ == name]
    return found


def test_every_error_class_is_a_robopocket_error_and_not_a_value_error() -> None:
    classes = _error_classes()
    assert len(classes) > 20
    assert [c.__qualname__ for c in classes if not issubclass(c, RobopocketError)] == []
    assert [c.__qualname__ for c in classes if issubclass(c, ValueError)] == []
