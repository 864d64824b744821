"""What every VLM backend speaks: messages of text and image parts in, one text answer out.

Backends are chosen by one spec string, the same on the command line and in the studio:
``openai:URL[#model]`` for an OpenAI-compatible server (vLLM / SGLang; docs/platform-notes.md, VLM serving),
``hf:PATH`` for a local transformers Qwen3-VL checkpoint, ``oracle`` for the sim oracle (stands in only
because no VLM can run on the project's CPU-only machines).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Literal, Protocol, runtime_checkable

import numpy as np

Role = Literal["system", "user", "assistant"]


class VlmError(RuntimeError):
    """A VLM call failed for good (transport failure after retries, server rejection, broken backend).

    The message is meant to be shown to users as is: it names the backend and what went wrong.
    """


@dataclass
class TextPart:
    text: str


@dataclass
class ImagePart:
    """An RGB uint8 image (H x W x 3); checked here so a wrong array fails at the call site, not in a server."""

    image: np.ndarray

    def __post_init__(self) -> None:
        img = self.image
        if not isinstance(img, np.ndarray) or img.dtype != np.uint8 or img.ndim != 3 or img.shape[2] != 3:
            desc = f"{img.dtype} {img.shape}" if isinstance(img, np.ndarray) else type(img).__name__
            raise ValueError(f"ImagePart needs an H x W x 3 uint8 RGB array, got {desc}")
        if img.shape[0] == 0 or img.shape[1] == 0:
            raise ValueError(f"ImagePart got an empty image {img.shape}")


Part = TextPart | ImagePart


@dataclass
class Message:
    """One chat turn. `hints` carries sim ground truth for the oracle only: real backends never send it."""

    role: Role
    parts: list[Part]
    hints: dict[str, Any] = field(default_factory=dict)

    @property
    def text(self) -> str:
        """All text parts joined, for backends and logs that want the words only."""
        return "\n".join(p.text for p in self.parts if isinstance(p, TextPart))

    @property
    def images(self) -> list[np.ndarray]:
        return [p.image for p in self.parts if isinstance(p, ImagePart)]


def user(*parts: str | np.ndarray | Part, hints: dict[str, Any] | None = None) -> Message:
    """A user message from strings and RGB arrays in order (the order the VLM sees them)."""
    return Message("user", [_as_part(p) for p in parts], dict(hints or {}))


def system(text: str) -> Message:
    return Message("system", [TextPart(text)])


def _as_part(p: str | np.ndarray | Part) -> Part:
    if isinstance(p, TextPart | ImagePart):
        return p
    if isinstance(p, str):
        return TextPart(p)
    return ImagePart(p)


def merged_hints(messages: list[Message]) -> dict[str, Any]:
    """All hints of a conversation, later messages winning (the oracle reads these)."""
    out: dict[str, Any] = {}
    for m in messages:
        out.update(m.hints)
    return out


@runtime_checkable
class VlmClient(Protocol):
    """A chat VLM. `label` is shown to users ("openai:http://…#model", "hf:PATH", "sim oracle")."""

    @property
    def label(self) -> str: ...

    def chat(self, messages: list[Message], *, max_tokens: int = 256) -> str:
        """Send the conversation, return the assistant's text. Raises VlmError when the call fails."""
        ...
