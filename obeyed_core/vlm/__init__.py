"""The VLM layer of object-centric grounding: backends, the three prompts, and robust answer parsing.

Backends by spec string (``make_vlm``): ``openai:URL[#model]`` (vLLM / SGLang), ``hf:PATH`` (local
transformers Qwen3-VL), ``oracle`` (sim ground truth, labelled "sim oracle"; only because no VLM runs here).
The HTTP and transformers backends live in their own modules and are imported when first asked for.
"""

from obeyed_core.vlm.base import (
    ImagePart,
    Message,
    Part,
    TextPart,
    VlmClient,
    VlmError,
    merged_hints,
    system,
    user,
)
from obeyed_core.vlm.oracle import ORACLE_LABEL, SimOracleVlm, answer_from_labels
from obeyed_core.vlm.parse import ParsedSelection, parse_names, parse_selection
from obeyed_core.vlm.prompts import match_crossview, parse_instruction, select_base
from obeyed_core.vlm.registry import make_vlm
from obeyed_core.vlm.rules import BIN_NAME, RULE_PARSER_LABEL, RuleParse, parse_instruction_rules

__all__ = [
    "BIN_NAME",
    "ORACLE_LABEL",
    "RULE_PARSER_LABEL",
    "ImagePart",
    "Message",
    "ParsedSelection",
    "Part",
    "RuleParse",
    "SimOracleVlm",
    "TextPart",
    "VlmClient",
    "VlmError",
    "answer_from_labels",
    "make_vlm",
    "match_crossview",
    "merged_hints",
    "parse_instruction",
    "parse_instruction_rules",
    "parse_names",
    "parse_selection",
    "select_base",
    "system",
    "user",
]
