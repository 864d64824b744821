"""Policies behind the grounding module: the protocol, the `--policy` registry, the openpi client.

`make_policy("openpi:HOST:PORT", keymap="ur5")` returns an `OpenpiPolicy`; "grounded-geometric" is built
in, and the sim registers "expert" with `register_policy` when `obeyed_core.sim.expert` is imported
(`obeyed_core.episode.runner.build_policy` does that first). The openpi client is imported lazily so that
this package stays cheap to import.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from obeyed_core.policy.base import (
    ACTION_DIM,
    EpisodeContext,
    Policy,
    PolicyError,
    PolicyStatus,
    Privileged,
    PrivilegedWorld,
)
from obeyed_core.policy.keymaps import KEYMAPS, KeyMap, build_observation, get_keymap
from obeyed_core.policy.registry import (
    PolicyFactory,
    make_policy,
    register_policy,
    registered_policies,
    split_spec,
)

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
    "EpisodeContext",
    "KEYMAPS",
    "KeyMap",
    "OpenpiPolicy",
    "Policy",
    "PolicyConnectionError",
    "PolicyError",
    "PolicyFactory",
    "PolicyProtocolError",
    "PolicyServerError",
    "PolicyStatus",
    "Privileged",
    "PrivilegedWorld",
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
