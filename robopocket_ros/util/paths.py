"""Where the package's shared files (config/, launch/) are, however it was installed."""

from __future__ import annotations

from pathlib import Path

PACKAGE = 'robopocket_ros'


def share_dir() -> Path:
    """The package's share directory: the ament index after a colcon build, else the source tree.

    A source checkout (``pip install -e .``) keeps ``config/`` next to the Python packages;
    an installed package (colcon, or ``pip install .``) finds its share directory through the
    ament index (``AMENT_PREFIX_PATH``) or under the interpreter's prefix.
    """
    source_root = Path(__file__).resolve().parents[2]
    if (source_root / 'config').is_dir() and (source_root / 'package.xml').is_file():
        return source_root
    try:
        from ament_index_python.packages import (
            PackageNotFoundError,
            get_package_share_directory,
        )

        try:
            return Path(get_package_share_directory(PACKAGE))
        except PackageNotFoundError:
            pass
    except ImportError:
        pass
    import sys

    candidate = Path(sys.prefix) / 'share' / PACKAGE
    if candidate.is_dir():
        return candidate
    raise FileNotFoundError(
        f'cannot find the {PACKAGE} share directory (config/): not in a source checkout, '
        'not in AMENT_PREFIX_PATH and not under sys.prefix/share; source install/setup.bash'
    )


def config_dir() -> Path:
    """The directory holding one YAML parameter file per node and the robot description."""
    return share_dir() / 'config'


def config_file(name: str) -> Path:
    """A file in config/, with a clear error if it is missing."""
    path = config_dir() / name
    if not path.is_file():
        raise FileNotFoundError(f'config file {path} does not exist')
    return path
