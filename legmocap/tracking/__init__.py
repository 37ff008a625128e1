"""Articulated ICP tracking: solvers, initialisation, failure detection and recovery.

``Tracker(model, config, intrinsics).step(cloud) -> FrameFit`` (see ``docs/tracking.md``).
"""

from legmocap.tracking.tracker import STATUSES, FrameFit, Tracker

__all__ = ["FrameFit", "Tracker", "STATUSES"]
