"""The transformers Qwen3-VL backend on a tiny random checkpoint built here (docs/platform-notes.md, offline transformers test models; no downloads)."""

from __future__ import annotations

import json
import logging
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("transformers")

import torch  # noqa: E402
from tokenizers.pre_tokenizers import ByteLevel  # noqa: E402
from transformers import Qwen2Tokenizer, Qwen3VLConfig, Qwen3VLForConditionalGeneration  # noqa: E402
from transformers.models.qwen2_vl.image_processing_pil_qwen2_vl import Qwen2VLImageProcessorPil  # noqa: E402

from obeyed_core.vlm import ImagePart, Message, TextPart, make_vlm, parse_selection, select_base  # noqa: E402
from obeyed_core.vlm.hf import HfQwenVlm, image_only_processor_class  # noqa: E402

SPECIALS = [
    "<|im_start|>",
    "<|im_end|>",
    "<|vision_start|>",
    "<|vision_end|>",
    "<|image_pad|>",
    "<|video_pad|>",
]
# Minimal Qwen-style chat template: one <|vision_start|><|image_pad|><|vision_end|> per image, in order.
CHAT_TEMPLATE = (
    "{% for m in messages %}{{ '<|im_start|>' + m['role'] + '\n' }}"
    "{% if m['content'] is string %}{{ m['content'] }}{% else %}{% for c in m['content'] %}"
    "{% if c['type'] == 'image' %}{{ '<|vision_start|><|image_pad|><|vision_end|>' }}"
    "{% elif c['type'] == 'text' %}{{ c['text'] }}{% endif %}{% endfor %}{% endif %}"
    "{{ '<|im_end|>\n' }}{% endfor %}{% if add_generation_prompt %}{{ '<|im_start|>assistant\n' }}{% endif %}"
)


def _tiny_parts() -> tuple[Qwen2Tokenizer, Qwen2VLImageProcessorPil, Qwen3VLForConditionalGeneration]:
    vocab = {c: i for i, c in enumerate(sorted(ByteLevel.alphabet()))}
    tok = Qwen2Tokenizer(vocab=vocab, merges=[], additional_special_tokens=SPECIALS)
    ids = tok.convert_tokens_to_ids(SPECIALS)
    image_processor = Qwen2VLImageProcessorPil(
        patch_size=16,
        merge_size=2,
        temporal_patch_size=2,
        image_mean=[0.5] * 3,
        image_std=[0.5] * 3,
        size={"shortest_edge": 32 * 32, "longest_edge": 64 * 64},
    )
    config = Qwen3VLConfig(
        text_config={
            "vocab_size": len(tok),
            "hidden_size": 32,
            "intermediate_size": 64,
            "num_hidden_layers": 2,
            "num_attention_heads": 2,
            "num_key_value_heads": 1,
            "head_dim": 16,
            # mrope_section sums to head_dim / 2.
            "rope_parameters": {"rope_type": "default", "rope_theta": 10000.0, "mrope_section": [4, 2, 2]},
            "max_position_embeddings": 1024,
        },
        vision_config={
            "depth": 2,
            "hidden_size": 32,
            "intermediate_size": 64,
            "num_heads": 2,
            "patch_size": 16,
            "spatial_merge_size": 2,
            "temporal_patch_size": 2,
            "out_hidden_size": 32,  # = text hidden size
            "num_position_embeddings": 64,  # a perfect square
            "deepstack_visual_indexes": [0],  # < depth
        },
        image_token_id=ids[4],
        video_token_id=ids[5],
        vision_start_token_id=ids[2],
        vision_end_token_id=ids[3],
    )
    torch.manual_seed(0)
    return tok, image_processor, Qwen3VLForConditionalGeneration(config).eval()


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A folder laid out like a real Qwen3-VL checkpoint, including the video processor config that makes
    AutoProcessor demand torchvision."""
    path = tmp_path_factory.mktemp("tiny-qwen3-vl")
    tok, image_processor, model = _tiny_parts()
    model.save_pretrained(path)
    tok.save_pretrained(path)
    image_processor.save_pretrained(path)
    (path / "chat_template.jinja").write_text(CHAT_TEMPLATE)
    for name in ("preprocessor_config.json", "tokenizer_config.json"):
        cfg = json.loads((path / name).read_text())
        cfg["processor_class"] = "Qwen3VLProcessor"
        (path / name).write_text(json.dumps(cfg))
    video = json.loads((path / "preprocessor_config.json").read_text())
    video.update(video_processor_type="Qwen3VLVideoProcessor", fps=2)
    (path / "video_preprocessor_config.json").write_text(json.dumps(video))
    return path


@pytest.fixture(scope="module")
def backend(checkpoint: Path) -> HfQwenVlm:
    client = make_vlm(f"hf:{checkpoint}")
    assert isinstance(client, HfQwenVlm)
    return client


def _two_image_prompt() -> list[Message]:
    rng = np.random.default_rng(0)
    a = rng.integers(0, 256, (40, 60, 3), dtype=np.uint8)
    b = rng.integers(0, 256, (50, 50, 3), dtype=np.uint8)
    return [
        Message("system", [TextPart("Answer in JSON.")]),
        Message(
            "user",
            [
                TextPart("reference:"),
                ImagePart(a),
                TextPart("wrist:"),
                ImagePart(b),
                TextPart("which marks?"),
            ],
            {"labels": {1: "ignored by real backends"}},
        ),
    ]


def test_loads_the_real_qwen3vl_processor_with_torchvision_present(
    checkpoint: Path, caplog: pytest.LogCaptureFixture
) -> None:
    caplog.set_level(logging.WARNING, logger="obeyed_core.vlm.hf")
    client = HfQwenVlm(str(checkpoint))
    assert client.label == f"hf:{checkpoint}"
    # The project's torch stack carries a working torchvision, so AutoProcessor builds the full processor.
    assert type(client.processor).__name__ == "Qwen3VLProcessor"
    assert "image-only" not in caplog.text
    assert client.processor.tokenizer.convert_tokens_to_ids("<|im_end|>") in client.eos_token_ids


def test_two_images_reach_the_model_in_order(backend: HfQwenVlm) -> None:
    inputs = backend.build_inputs(_two_image_prompt())
    grid = inputs["image_grid_thw"]
    assert grid.shape == (2, 3)
    merge = backend.processor.image_processor.merge_size
    image_token = backend.model.config.image_token_id
    n_tokens = int((inputs["input_ids"] == image_token).sum())
    assert n_tokens == int((grid.prod(dim=1) // merge**2).sum())
    # The first image's tokens come before the second's text ("wrist:").
    text = backend.processor.tokenizer.decode(inputs["input_ids"][0])
    assert text.index("reference:") < text.index("<|image_pad|>") < text.index("wrist:")


def test_chat_returns_only_new_text_and_the_parser_copes(backend: HfQwenVlm) -> None:
    messages = _two_image_prompt()
    out = backend.chat(messages, max_tokens=6)
    assert isinstance(out, str)
    # Byte-level tokens: at most one character each, so the prompt was not echoed back.
    assert len(out) <= 6
    assert backend.chat(messages, max_tokens=6) == out  # greedy: reproducible
    parsed = parse_selection(out, ["ketchup bottle", "grey bin"], [1, 2])
    assert set(parsed.marks) == {"ketchup bottle", "grey bin"}


def test_select_base_runs_end_to_end(backend: HfQwenVlm) -> None:
    img = np.full((48, 64, 3), 127, np.uint8)
    marks, raw = select_base(backend, img, ["ketchup bottle", "grey bin"], [1, 2, 3])
    assert isinstance(raw, str)
    assert set(marks) == {"ketchup bottle", "grey bin"}
    assert all(set(v) <= {1, 2, 3} for v in marks.values())


def test_folder_saved_by_the_image_only_processor_loads_too(
    checkpoint: Path, tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    # AutoProcessor returns only the tokenizer for such a folder (docs/platform-notes.md, offline transformers test models); the backend notices.
    src = HfQwenVlm(str(checkpoint))
    image_only_processor_class()(
        image_processor=src.processor.image_processor,
        tokenizer=src.processor.tokenizer,
        chat_template=CHAT_TEMPLATE,
    ).save_pretrained(tmp_path)
    src.model.save_pretrained(tmp_path)
    caplog.set_level(logging.WARNING, logger="obeyed_core.vlm.hf")
    client = HfQwenVlm(str(tmp_path))
    assert client.processor.image_processor is not None
    assert "without an image processor" in caplog.text
    assert client.chat(_two_image_prompt(), max_tokens=3) == src.chat(_two_image_prompt(), max_tokens=3)


def test_missing_folder_is_a_clear_error(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match="no such model folder"):
        make_vlm(f"hf:{tmp_path / 'nope'}")
