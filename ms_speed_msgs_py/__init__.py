"""
Message definitions of ms_speed_planner, as .msg text.

The definitions live in ``msg/*.msg`` beside this file.  Bags register them
at run time (``rosbags.typesys.get_types_from_msg``), so no build step is
needed; the node publishes the same content live on standard types (see
:data:`PROFILE_ARRAY_FIELDS`).
"""

from __future__ import annotations

from pathlib import Path

MSG_DIR = Path(__file__).resolve().parent / "msg"
PACKAGE = "ms_speed_msgs_py"
PLANNED_PROFILE = f"{PACKAGE}/msg/PlannedProfile"
"""Full ROS type name of the planned-profile message."""

PROFILE_ARRAY_FIELDS = ("s_m", "t_s", "v_mps", "a_t_mps2", "a_n_mps2", "j_mps3", "h", "msi_pct")
"""Row order of the std_msgs/Float64MultiArray the node publishes live (j_mps3 padded with a last 0)."""


def msg_text(name: str) -> str:
    """Return the .msg text of message ``name`` (e.g. ``"PlannedProfile"``)."""
    path = MSG_DIR / f"{name}.msg"
    if not path.is_file():
        raise FileNotFoundError(f"no message definition {name!r} in {MSG_DIR}")
    return path.read_text()


def msg_definitions() -> dict[str, str]:
    """Return ``{full type name: .msg text}`` of every message of this package."""
    return {f"{PACKAGE}/msg/{p.stem}": p.read_text() for p in sorted(MSG_DIR.glob("*.msg"))}
