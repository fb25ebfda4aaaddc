"""rosbags typestore with the project's own messages registered from their .msg text."""

from __future__ import annotations

import sys
from functools import lru_cache
from pathlib import Path

from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

PACKAGE = 'aist_selfdiag_msgs'


def msg_dir() -> Path:
    """Where the project's .msg files are: the installed interface package, else the repo."""
    in_prefix = Path(sys.prefix) / 'share' / PACKAGE / 'msg'
    if in_prefix.is_dir():
        return in_prefix
    try:
        from ament_index_python.packages import get_package_share_directory

        installed = Path(get_package_share_directory(PACKAGE)) / 'msg'
        if installed.is_dir():
            return installed
    except Exception:  # noqa: BLE001 - ament index absent or package not installed
        pass
    return Path(__file__).resolve().parents[2] / 'msg_defs' / 'msg'


@lru_cache(maxsize=1)
def typestore() -> Typestore:
    """ROS 2 Jazzy typestore plus aist_selfdiag_msgs."""
    store = get_typestore(Stores.ROS2_JAZZY)
    types = {}
    for f in sorted(msg_dir().glob('*.msg')):
        types.update(get_types_from_msg(f.read_text(), f'{PACKAGE}/msg/{f.stem}'))
    store.register(types)
    return store
