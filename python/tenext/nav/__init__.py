"""Navigation over classified scans: the path-following controller (DESIGN.md section 7).

Everything here is numpy and the standard library; navigation never imports torch (the RRT planner and the
spatial queries live in the Rust core).
"""

from __future__ import annotations

from tenext.nav.controller import (
    Command,
    ControllerParams,
    FollowResult,
    Lookahead,
    Pose,
    control,
    follow_path,
    lookahead_target,
    tracking_errors,
    unicycle_step,
    wrap_angle,
)

__all__ = [
    "Command",
    "ControllerParams",
    "FollowResult",
    "Lookahead",
    "Pose",
    "control",
    "follow_path",
    "lookahead_target",
    "tracking_errors",
    "unicycle_step",
    "wrap_angle",
]
