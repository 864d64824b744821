"""Local transformers backend for Qwen3-VL checkpoints (``hf:PATH``), greedy decoding.

The project's extras install torch 2.14.1 with torchvision 0.29.1, a pair that works together, so
``AutoProcessor`` builds the full ``Qwen3VLProcessor``. A user's own environment may lack torchvision;
``Qwen3VLProcessor`` then fails for want of its video processor, and only in that case we fall back to a
subclass that leaves the video processor out (images go through the same real code; videos, which
grounding never sends, are not supported), with a warning that says so. A torchvision that is installed but
broken (built for another torch: "operator torchvision::nms does not exist") is an error naming the fix,
not a fallback. A folder saved by that subclass loads as a bare tokenizer through AutoProcessor and is
reloaded with the subclass too.

transformers (and torch) are imported lazily: they are the optional ``hf`` extra.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import numpy as np

from obeyed_core.extras import import_extra
from obeyed_core.vlm.base import ImagePart, Message, VlmError

log = logging.getLogger(__name__)

WHAT = "the hf: VLM backend"


def _import_transformers() -> Any:
    """transformers and torch, or an ExtraError (a ValueError too: one CLI line) naming the `hf` extra."""
    import_extra("torch", extra="hf", what=WHAT)
    return import_extra("transformers", extra="hf", what=WHAT)


def _torchvision_installed() -> bool:
    """True when torchvision is present and imports; an installed but broken one is an ExtraError."""
    import importlib.util

    if importlib.util.find_spec("torchvision") is None:
        return False
    import_extra("torchvision", extra="hf", what=WHAT)
    return True


def image_only_processor_class() -> type[Any]:
    """Qwen3VLProcessor without its video processor, for environments without torchvision.

    ProcessorMixin reads its sub-processors from the ``__init__`` signature, so the subclass signature
    omits ``video_processor`` and passes None up; everything else is the real Qwen3-VL processing code.
    """
    from transformers import Qwen3VLProcessor

    class Qwen3VLImageOnlyProcessor(Qwen3VLProcessor):
        def __init__(
            self,
            image_processor: Any = None,
            tokenizer: Any = None,
            chat_template: str | None = None,
            **kwargs: Any,
        ) -> None:
            super().__init__(image_processor, tokenizer, None, chat_template=chat_template, **kwargs)

    return Qwen3VLImageOnlyProcessor


def load_processor(path: str) -> Any:
    """AutoProcessor, or the image-only subclass when torchvision is not installed."""
    transformers = _import_transformers()
    has_torchvision = _torchvision_installed()
    try:
        proc = transformers.AutoProcessor.from_pretrained(path)
    except ImportError as e:
        if has_torchvision or "torchvision" not in str(e).lower():
            raise
        log.warning(
            "hf:%s: torchvision is not installed in this environment and the Qwen3-VL video processor needs "
            "it (%s); using the image-only Qwen3VLProcessor subclass (images work, videos do not). "
            "Install the `hf` extra, which brings torchvision 0.29.1, for the full processor",
            path,
            next((line for line in str(e).splitlines() if line.strip()), type(e).__name__),
        )
        return image_only_processor_class().from_pretrained(path)
    if getattr(proc, "image_processor", None) is None:
        log.warning(
            "hf:%s: AutoProcessor gave a %s without an image processor (a folder saved by the image-only "
            "processor); loading it with the image-only Qwen3VLProcessor subclass",
            path,
            type(proc).__name__,
        )
        return image_only_processor_class().from_pretrained(path)
    return proc


class HfQwenVlm:
    """A VlmClient running a Qwen3-VL checkpoint folder with transformers.

    Args:
        path: folder with config.json, weights, tokenizer, image processor config and chat template.
        device: torch device; None picks "cuda" when available, else "cpu".
        dtype: torch dtype name for the weights ("auto" keeps the checkpoint's).
    """

    def __init__(self, path: str, *, device: str | None = None, dtype: str = "auto") -> None:
        transformers = _import_transformers()
        import torch

        if not Path(path).is_dir():
            raise FileNotFoundError(f"hf:{path}: no such model folder")
        self.path = path
        self.label = f"hf:{path}"
        self.device = device or ("cuda" if torch.cuda.is_available() else "cpu")
        self.processor = load_processor(path)
        self.model = transformers.Qwen3VLForConditionalGeneration.from_pretrained(path, dtype=dtype)
        self.model.to(self.device).eval()
        tok = self.processor.tokenizer
        # Passed explicitly: Qwen3-VL checkpoints end a chat turn with <|im_end|>, which is not always the
        # generation config's eos; without it generation stops at max length only.
        im_end = tok.convert_tokens_to_ids("<|im_end|>")
        eos = [im_end] if im_end is not None and im_end != tok.unk_token_id else []
        gen_eos = self.model.generation_config.eos_token_id
        eos += gen_eos if isinstance(gen_eos, list) else [gen_eos]
        eos.append(tok.eos_token_id)
        self.eos_token_ids = [int(i) for i in dict.fromkeys(eos) if i is not None]
        if not self.eos_token_ids:
            raise VlmError(f"hf:{path}: the tokenizer has no <|im_end|> or end-of-text token to stop at")
        self.pad_token_id = tok.pad_token_id if tok.pad_token_id is not None else self.eos_token_ids[0]

    def build_inputs(self, messages: list[Message]) -> Any:
        """Chat template + processor over the messages, images in prompt order; `hints` are not used."""
        from PIL import Image

        conv = [
            {
                "role": m.role,
                "content": [
                    {"type": "image", "image": Image.fromarray(np.ascontiguousarray(p.image))}
                    if isinstance(p, ImagePart)
                    else {"type": "text", "text": p.text}
                    for p in m.parts
                ],
            }
            for m in messages
        ]
        inputs = self.processor.apply_chat_template(
            conv, add_generation_prompt=True, tokenize=True, return_dict=True, return_tensors="pt"
        )
        return inputs.to(self.device)

    def chat(self, messages: list[Message], *, max_tokens: int = 256) -> str:
        import torch

        inputs = self.build_inputs(messages)
        try:
            with torch.inference_mode():
                out = self.model.generate(
                    **inputs,
                    max_new_tokens=int(max_tokens),
                    do_sample=False,
                    eos_token_id=self.eos_token_ids,
                    pad_token_id=self.pad_token_id,
                )
        except (RuntimeError, ValueError) as e:
            raise VlmError(f"{self.label}: generation failed: {e}") from e
        new_tokens = out[:, inputs["input_ids"].shape[1] :]
        return str(self.processor.batch_decode(new_tokens, skip_special_tokens=True)[0])
