"""One error tree: every exception class of the core and the adapters is a RobopocketError."""

from __future__ import annotations

import importlib
import inspect
import pkgutil
import re
from pathlib import Path

import robopocket_ros
from robopocket_ros.domain.errors import RobopocketError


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


def _documented_tree() -> dict[str, str]:
    """Each class of the error tree drawn in docs/packaging.md (*Errors*), with its parent."""
    text = (Path(__file__).resolve().parent.parent / 'docs' / 'packaging.md').read_text('utf8')
    block = text.split('\n```\nRobopocketError', 1)[1].split('\n```', 1)[0]
    parents: dict[str, str] = {}
    stack = ['RobopocketError']
    for line in block.splitlines()[1:]:
        match = re.match(r'([│ ]*)[├└]── (\w+)', line)
        assert match, line
        depth = len(match.group(1)) // 4 + 1
        del stack[depth:]
        parents[match.group(2)] = stack[-1]
        stack.append(match.group(2))
    return parents


def test_the_documented_error_tree_is_complete() -> None:
    classes = {c for c in _error_classes() if c is not RobopocketError}
    actual = {c.__name__: c.__mro__[1].__name__ for c in classes}
    assert _documented_tree() == actual


def test_every_error_lives_in_its_subpackages_errors_module() -> None:
    assert [f'{c.__module__}.{c.__qualname__}' for c in _error_classes()
            if not c.__module__.endswith('.errors')] == []
