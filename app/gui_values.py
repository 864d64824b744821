"""Setting a viser GUI input's value, in one typed place.

viser 1.1.1 defines the setter of `_GuiInputHandle.value` after another method instead of straight after
its getter, so mypy reads `value` as a read-only property and flags every `handle.value = x`, though the
assignment works (it sends the value to the browsers and runs the input's update callbacks). Every studio
module sets GUI values through `set_value`, which keeps the one ignore that this needs; when viser puts
the setter back beside its getter, mypy reports that ignore as unused.
"""

from __future__ import annotations

from typing import TypeVar

import viser

T = TypeVar("T")


def set_value(handle: viser.GuiInputHandle[T], value: T) -> None:
    """`handle.value = value`: update the input in every browser and run its on_update callbacks."""
    handle.value = value  # type: ignore[misc]  # viser 1.1.1: the setter is not adjacent to its getter
