"""TUM trajectory lines (``t_seconds tx ty tz qx qy qz qw``): the one place their format is written.

TUM is the one file format whose quaternions are scalar last (DESIGN.md).
"""

from __future__ import annotations

from core.geometry import Pose


def tum_line(t_ns: int, pose: Pose) -> str:
    """One TUM line: time in seconds, position (m), quaternion x y z w (TUM's order)."""
    q, t = pose.q_wxyz, pose.t
    return (f"{t_ns / 1e9:.9f} {t[0]:.9f} {t[1]:.9f} {t[2]:.9f} "
            f"{q[1]:.9f} {q[2]:.9f} {q[3]:.9f} {q[0]:.9f}")
