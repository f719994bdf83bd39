"""Exceptions raised by tenext.

Bad shapes, dtypes and values raise the builtin ``ValueError``; coordinates outside the packable key
range raise ``OverflowError``; everything else that is tenext's own derives from `TenextError`.
"""

from __future__ import annotations

from tenext._core import TenextError

__all__ = ["TenextError"]
