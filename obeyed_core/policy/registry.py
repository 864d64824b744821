"""The `--policy` registry: a spec string ("expert", "grounded-geometric", "openpi:HOST:PORT") -> a Policy.

Kept apart from `base.py` (the protocol every policy implements) so that the implementations import the
protocol and only this module imports the implementations: no import circle. Built-in backends are imported
when they are asked for, so `import obeyed_core.policy` stays cheap and needs no websockets.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Protocol

from obeyed_core.policy.base import Policy


class PolicyFactory(Protocol):
    """Builds a policy from the part of the spec after `prefix:` ("" when there is none) plus options."""

    def __call__(self, arg: str, /, **options: Any) -> Policy: ...


def _make_openpi(arg: str, /, **options: Any) -> Policy:
    from obeyed_core.policy.openpi import OpenpiPolicy

    return OpenpiPolicy.from_spec(f"openpi:{arg}", **options)


def _make_geometric(arg: str, /, **options: Any) -> Policy:
    from obeyed_core.policy.geometric import GroundedGeometricPolicy

    if arg:
        raise ValueError(f"grounded-geometric takes no argument, got {arg!r}")
    return GroundedGeometricPolicy(**options)


_REGISTRY: dict[str, PolicyFactory] = {"openpi": _make_openpi, "grounded-geometric": _make_geometric}


def register_policy(prefix: str, factory: PolicyFactory | Callable[..., Policy], *, replace: bool = False) -> None:
    """Make `make_policy(f"{prefix}:...")` (or just `prefix`) call `factory`.

    Registering the same factory twice is a no-op, so modules may register at import time; a different
    factory under a taken prefix is an error unless `replace=True`, so two backends never shadow each other
    silently.
    """
    if not prefix or ":" in prefix or prefix != prefix.strip():
        raise ValueError(f"policy prefix must be a non-empty word without ':' or spaces, got {prefix!r}")
    known = _REGISTRY.get(prefix)
    if known is not None and known is not factory and not replace:
        raise ValueError(f"policy prefix {prefix!r} is already registered (pass replace=True to override)")
    _REGISTRY[prefix] = factory


def registered_policies() -> list[str]:
    """The prefixes `make_policy` accepts, sorted."""
    return sorted(_REGISTRY)


def split_spec(spec: str) -> tuple[str, str]:
    """`"openpi:host:8000"` -> `("openpi", "host:8000")`; `"expert"` -> `("expert", "")`."""
    prefix, _, arg = spec.strip().partition(":")
    return prefix, arg


def make_policy(spec: str, **options: Any) -> Policy:
    """Build the policy a `--policy` string names; `options` go to the backend's factory.

    Raises:
        ValueError: unknown prefix (the message lists the known ones) or a malformed spec.
    """
    prefix, arg = split_spec(spec)
    factory = _REGISTRY.get(prefix)
    if factory is None:
        raise ValueError(f"unknown policy {spec!r}: expected one of {', '.join(registered_policies())} "
                         f"(e.g. 'openpi:HOST:PORT')")
    policy = factory(arg, **options)
    if not isinstance(policy, Policy):
        raise TypeError(f"policy factory for {prefix!r} returned {type(policy).__name__}, which is not a Policy")
    return policy
