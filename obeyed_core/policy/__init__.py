"""Policies behind the grounding module: the protocol, the `--policy` registry, the openpi client.

`make_policy("openpi:HOST:PORT", keymap="ur5")` returns an `OpenpiPolicy`; other backends ("expert",
"grounded-geometric") register themselves with `register_policy`. The openpi client is imported lazily so
that this package stays cheap to import.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from obeyed_core.policy.base import (
    ACTION_DIM,
    Policy,
    PolicyError,
    PolicyFactory,
    make_policy,
    register_policy,
    registered_policies,
    split_spec,
)
from obeyed_core.policy.keymaps import KEYMAPS, KeyMap, build_observation, get_keymap

if TYPE_CHECKING:
    from obeyed_core.policy.openpi import (
        OpenpiPolicy,
        PolicyConnectionError,
        PolicyProtocolError,
        PolicyServerError,
        check_health,
        parse_openpi_spec,
    )

_LAZY = {"OpenpiPolicy", "PolicyConnectionError", "PolicyProtocolError", "PolicyServerError", "check_health",
         "parse_openpi_spec"}

__all__ = [
    "ACTION_DIM",
    "KEYMAPS",
    "KeyMap",
    "OpenpiPolicy",
    "Policy",
    "PolicyConnectionError",
    "PolicyError",
    "PolicyFactory",
    "PolicyProtocolError",
    "PolicyServerError",
    "build_observation",
    "check_health",
    "get_keymap",
    "make_policy",
    "parse_openpi_spec",
    "register_policy",
    "registered_policies",
    "split_spec",
]


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        from obeyed_core.policy import openpi

        return getattr(openpi, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
