"""Local transformers backend for Qwen3-VL checkpoints (``hf:PATH``), greedy decoding.

The processor needs care on torchvision-free installs (REFERENCE §11): ``Qwen3VLProcessor`` insists on its
video processor, which needs torchvision, and torchvision must stay uninstalled beside the CPU torch. We
try ``AutoProcessor`` first and fall back to a subclass that leaves the video processor out only when
AutoProcessor fails for that reason (or returns a bare tokenizer, which it does for a folder saved by that
subclass); the fallback is logged. Images work through the same real code; videos are not supported then,
which grounding never needs.

transformers (and torch) are imported lazily: they are the optional ``hf`` extra.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import numpy as np

from obeyed_core.vlm.base import ImagePart, Message, VlmError

log = logging.getLogger(__name__)

HF_EXTRA_HINT = "the hf: VLM backend needs the 'hf' extra: pip install 'obeyed-studio[hf]' (transformers)"


def _import_transformers() -> Any:
    try:
        import torch  # noqa: F401
        import transformers
    except ImportError as e:
        raise ImportError(f"{HF_EXTRA_HINT} ({e})") from e
    return transformers


def image_only_processor_class() -> type:
    """Qwen3VLProcessor without its video processor (REFERENCE §11).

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
    """AutoProcessor, or the image-only subclass when torchvision's absence breaks AutoProcessor."""
    transformers = _import_transformers()
    try:
        proc = transformers.AutoProcessor.from_pretrained(path)
    except ImportError as e:
        if "torchvision" not in str(e).lower():
            raise
        log.warning(
            "hf:%s: AutoProcessor needs torchvision for the Qwen3-VL video processor (%s); using the "
            "image-only Qwen3VLProcessor subclass instead (images work, videos do not)",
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
        # Passed explicitly (REFERENCE §11): generation stops at the chat turn end, not at max length only.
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
