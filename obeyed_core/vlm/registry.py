"""The `--vlm` spec string -> a backend: ``openai:URL[#model]``, ``hf:PATH`` or ``oracle``.

Apart from `base.py` (what every backend speaks) so the backends import the protocol and only this module
imports the backends, each when it is first asked for (the HTTP and transformers ones are heavy).
"""

from __future__ import annotations

from pathlib import Path

from obeyed_core.vlm.base import VlmClient

SPEC_HELP = "expected 'openai:URL[#model]' (e.g. openai:http://127.0.0.1:8000/v1), 'hf:PATH' or 'oracle'"


def make_vlm(spec: str) -> VlmClient:
    """Build a backend from its spec string (the CLI's --vlm value)."""
    s = spec.strip()
    if s.startswith("openai:"):
        rest = s[len("openai:") :]
        url, _, model = rest.partition("#")
        if not url.startswith(("http://", "https://")):
            raise ValueError(f"VLM spec {spec!r}: the URL must start with http:// or https://; {SPEC_HELP}")
        from obeyed_core.vlm.openai import OpenAIVlm

        return OpenAIVlm(url, model=model or None)
    if s.startswith("hf:"):
        path = s[len("hf:") :]
        if not path:
            raise ValueError(f"VLM spec {spec!r} names no model folder; {SPEC_HELP}")
        if not Path(path).expanduser().exists():  # before importing torch and transformers (many seconds)
            raise FileNotFoundError(f"hf:{path}: no such model folder")
        from obeyed_core.vlm.hf import HfQwenVlm

        return HfQwenVlm(path)
    if s == "oracle":
        from obeyed_core.vlm.oracle import SimOracleVlm

        return SimOracleVlm()
    raise ValueError(f"unknown VLM spec {spec!r}; {SPEC_HELP}")
