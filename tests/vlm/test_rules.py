"""The rule parser on the paper's four templates, spatial phrases, paraphrases and unreadable text."""

from __future__ import annotations

import pytest

from obeyed_core.vlm.rules import BIN_NAME, parse_instruction_rules

# The paper's training objects (appendix "Training data curation") and templates ("Language prompts").
OBJECTS = [
    "spice bottle",
    "green coffee bag",
    "mustard bottle",
    "ketchup bottle",
    "mayonnaise bottle",
    "food can",
    "spam tin",
    "green oil bottle",
]
TEMPLATES = {
    1: "place {} in the bin",
    2: "put {} into the bin",
    3: "pick up {} and place it in the bin",
    4: "grasp {} and drop it into the bin",
}


@pytest.mark.parametrize("template", sorted(TEMPLATES))
@pytest.mark.parametrize("obj", OBJECTS)
@pytest.mark.parametrize("article", ["", "the "])
def test_paper_templates(template: int, obj: str, article: str) -> None:
    got = parse_instruction_rules(TEMPLATES[template].format(article + obj))
    assert got.names == [obj, BIN_NAME]
    assert got.template == template
    assert got.spatial is None
    assert got.category == obj
    assert got.ok and not got.problem


@pytest.mark.parametrize(
    ("text", "name", "template"),
    [
        ("Place the Ketchup Bottle in the bin.", "ketchup bottle", 1),
        ("  PUT   mustard into the grey bin!!", "mustard", 2),
        ("put mustard in the bin", "mustard", 2),
        ("Please pick up the spam tin and place it in the bin.", "spam tin", 3),
        ("grasp the food can, and drop it into the bin", "food can", 4),
        ("place the kellogg's box in the gray bin", "kellogg's box", 1),
    ],
)
def test_case_punctuation_and_small_variants(text: str, name: str, template: int) -> None:
    got = parse_instruction_rules(text)
    assert got.names == [name, BIN_NAME]
    assert got.template == template


@pytest.mark.parametrize(
    ("text", "spatial", "name", "category"),
    [
        ("place the left object in the bin", "left", "left object", None),
        ("put the right object into the bin", "right", "right object", None),
        ("place the middle object in the bin", "middle", "middle object", None),
        ("place the object in the center in the bin", "middle", "middle object", None),
        ("put the one on the left into the bin", "left", "left object", None),
        ("place the rightmost object in the bin", "right", "right object", None),
        ("pick up the left-most item and place it in the bin", "left", "left object", None),
        ("put the left kettle in the bin", "left", "left kettle", "kettle"),
    ],
)
def test_spatial_references(text: str, spatial: str, name: str, category: str | None) -> None:
    got = parse_instruction_rules(text)
    assert got.spatial == spatial
    assert got.names == [name, BIN_NAME]
    assert got.category == category


@pytest.mark.parametrize(
    ("text", "name"),
    [
        ("move the food can to the bin", "food can"),
        ("throw the spam tin into the bin", "spam tin"),
        ("pick the ketchup up and put it in the bin", "ketchup"),
        ("the spice bottle in the bin", "spice bottle"),
        ("grab the mustard bottle", "mustard bottle"),
    ],
)
def test_other_phrasings_best_effort(text: str, name: str) -> None:
    got = parse_instruction_rules(text)
    assert got.names == [name, BIN_NAME]
    assert got.template is None
    assert got.notes  # says it was not a paper template


@pytest.mark.parametrize(
    "text", ["", "   ", "hello there", "what is on the table?", "place in the bin", "put it into the bin"]
)
def test_unreadable_instruction_is_a_clear_failure(text: str) -> None:
    got = parse_instruction_rules(text)
    assert got.names == []
    assert not got.ok
    assert got.problem
