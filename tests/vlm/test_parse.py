"""Answer parsing: exact readings of the shapes VLMs really produce, and fuzzing for never-raise invariants."""

from __future__ import annotations

import json

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from obeyed_core.vlm.parse import MAX_NAMES, parse_names, parse_selection

NAMES = ["ketchup bottle", "grey bin"]
VALID = [1, 2, 3, 4, 5, 6]
POOL = [
    "ketchup bottle",
    "grey bin",
    "mustard bottle",
    "spam tin",
    "left object",
    "food can",
    "green coffee bag",
]
FUZZ = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ('```json\n{"ketchup bottle": [3], "grey bin": [5]}\n```', {"ketchup bottle": [3], "grey bin": [5]}),
        (
            "```python\n{'ketchup bottle': [3, 4], 'grey bin': []}\n```",
            {"ketchup bottle": [3, 4], "grey bin": []},
        ),
        (
            "Sure! Here it is: {'Ketchup Bottle': [2,], 'grey bin': [6],} Hope this helps.",
            {"ketchup bottle": [2], "grey bin": [6]},
        ),
        ("{ketchup bottle: [1], grey bin: [2]}", {"ketchup bottle": [1], "grey bin": [2]}),
        (
            '{"ketchup bottle": "mark 3", "grey bin": ["#4", "5"]}',
            {"ketchup bottle": [3], "grey bin": [4, 5]},
        ),
        ('{"ketchup bottle": None, "grey bin": 2.0}', {"ketchup bottle": [], "grey bin": [2]}),
        ('{"ketchup bottle": null, "grey bin": true}', {"ketchup bottle": [], "grey bin": []}),
        ('{"ketchup": [3], "gray bin": [4]}', {"ketchup bottle": [3], "grey bin": [4]}),
        ('{"ketchup bottle": [1, 2], "grey bin": [3', {"ketchup bottle": [1, 2], "grey bin": [3]}),
        ('{"objects": {"ketchup bottle": [2], "grey bin": [1]}}', {"ketchup bottle": [2], "grey bin": [1]}),
        (
            '[{"name": "grey bin", "marks": [5]}, {"name": "ketchup bottle", "mark": 1}]',
            {"ketchup bottle": [1], "grey bin": [5]},
        ),
        ("ketchup bottle: 2, 3\n- grey bin: none", {"ketchup bottle": [2, 3], "grey bin": []}),
        (
            "<think>maybe {'grey bin': [1]}</think>{\"grey bin\": [6]}",
            {"ketchup bottle": [], "grey bin": [6]},
        ),
        ("\u201cketchup bottle\u201d: [4]", {"ketchup bottle": [4], "grey bin": []}),
        ("I cannot see these objects.", {"ketchup bottle": [], "grey bin": []}),
        ("", {"ketchup bottle": [], "grey bin": []}),
    ],
)
def test_reads_real_answer_shapes(text: str, expected: dict[str, list[int]]) -> None:
    got = parse_selection(text, NAMES, VALID)
    assert got.marks == expected
    assert got.raw == text


def test_invalid_ids_dropped_and_noted() -> None:
    got = parse_selection('{"ketchup bottle": [3, 42, 0], "grey bin": [-1, 5]}', NAMES, VALID)
    assert got.marks == {"ketchup bottle": [3], "grey bin": [5]}
    assert any("42" in p for p in got.problems)


def test_mark_claimed_twice_goes_to_the_first_requested_name() -> None:
    # The answer lists the bin first, but "ketchup bottle" comes first in `names`: it keeps mark 2.
    got = parse_selection('{"grey bin": [2, 4], "ketchup bottle": [2]}', NAMES, VALID)
    assert got.marks == {"ketchup bottle": [2], "grey bin": [4]}
    assert any("mark 2" in p for p in got.problems)


def test_missing_and_unknown_keys_are_noted() -> None:
    got = parse_selection('{"ketchup bottle": [1], "robot arm": [2]}', NAMES, VALID)
    assert got.marks == {"ketchup bottle": [1], "grey bin": []}
    assert any("robot arm" in p for p in got.problems)
    assert any("grey bin" in p and "absent" in p for p in got.problems)


def test_ambiguous_partial_key_matches_nothing() -> None:
    got = parse_selection('{"bottle": [1]}', ["ketchup bottle", "mustard bottle"], VALID)
    assert got.marks == {"ketchup bottle": [], "mustard bottle": []}


def test_clean_answer_has_no_problems() -> None:
    assert parse_selection('{"ketchup bottle": [1], "grey bin": [2]}', NAMES, VALID).problems == []


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ('```json\n["ketchup bottle", "grey bin"]\n```', ["ketchup bottle", "grey bin"]),
        ("['The Ketchup Bottle', 'Grey Bin',]", ["ketchup bottle", "grey bin"]),
        ('Objects: ["mustard", "grey bin"', ["mustard", "grey bin"]),
        ('{"objects": ["spam tin", "grey bin"]}', ["spam tin", "grey bin"]),
        ("1. left object\n2. grey bin", ["left object", "grey bin"]),
        ('[["food can"], "grey bin", 3, "food can"]', ["food can", "grey bin"]),
        ("", []),
    ],
)
def test_parse_names_shapes(text: str, expected: list[str]) -> None:
    assert parse_names(text) == expected


# ------------------------------------------------------------------------------------------------- fuzzing


def _check_invariants(text: str, names: list[str], valid: list[int]) -> None:
    got = parse_selection(text, names, valid)
    assert list(got.marks) == list(dict.fromkeys(names))
    seen: set[int] = set()
    for ids in got.marks.values():
        assert all(isinstance(i, int) for i in ids)
        assert set(ids) <= set(valid)
        assert len(ids) == len(set(ids))
        assert not (seen & set(ids)), "an id under two names"
        seen |= set(ids)


names_st = st.lists(st.sampled_from(POOL), min_size=1, max_size=4)
valid_st = st.lists(st.integers(1, 12), max_size=12, unique=True)


@FUZZ
@given(text=st.text(max_size=300), names=names_st, valid=valid_st)
def test_any_text_never_raises(text: str, names: list[str], valid: list[int]) -> None:
    _check_invariants(text, names, valid)


value_st = st.one_of(
    st.integers(-3, 20),
    st.floats(allow_nan=True, allow_infinity=True),
    st.none(),
    st.booleans(),
    st.text(max_size=8),
    st.from_regex(r"(mark|#|id) ?\d{1,2}", fullmatch=True),
    st.lists(
        st.one_of(st.integers(-3, 20), st.from_regex(r"mark \d{1,2}", fullmatch=True), st.none()), max_size=5
    ),
    st.dictionaries(
        st.sampled_from(["marks", "id", "conf"]), st.lists(st.integers(0, 20), max_size=3), max_size=2
    ),
)
key_st = st.one_of(
    st.sampled_from(POOL + ["Ketchup", "GREY BIN", "bin", "mustard", "robot arm"]), st.text(max_size=10)
)


@st.composite
def near_json(draw: st.DrawFn) -> str:
    """Answers as VLMs garble them: JSON or Python repr, unquoted keys, trailing commas, fences, chatter,
    truncation."""
    d = draw(st.dictionaries(key_st, value_st, max_size=6))
    style = draw(st.sampled_from(["json", "repr", "unquoted"]))
    if style == "json":
        s = json.dumps(d, allow_nan=True)
    elif style == "repr":
        s = repr(d)
    else:
        s = "{" + ", ".join(f"{k}: {json.dumps(v, allow_nan=True)}" for k, v in d.items()) + "}"
    if draw(st.booleans()):
        s = s.replace("]", ",]").replace("}", ",}")
    if draw(st.booleans()):
        s = s[: draw(st.integers(0, len(s)))]
    if draw(st.booleans()):
        s = f"```{draw(st.sampled_from(['json', 'python', '']))}\n{s}\n```"
    return (
        draw(st.sampled_from(["", "Answer: ", "Sure!\n"]))
        + s
        + draw(st.sampled_from(["", " Done.", "\n```"]))
    )


@FUZZ
@given(text=near_json(), names=names_st, valid=valid_st)
def test_near_json_never_raises(text: str, names: list[str], valid: list[int]) -> None:
    _check_invariants(text, names, valid)


@st.composite
def clean_answer(draw: st.DrawFn) -> tuple[list[str], list[int], dict[str, list[int]]]:
    names = draw(st.lists(st.sampled_from(POOL), min_size=1, max_size=4, unique=True))
    valid = list(range(1, draw(st.integers(1, 12)) + 1))
    pool = list(draw(st.permutations(valid)))
    answer: dict[str, list[int]] = {}
    for n in names:
        k = draw(st.integers(0, min(3, len(pool))))
        answer[n], pool = pool[:k], pool[k:]
    return names, valid, answer


@FUZZ
@given(case=clean_answer(), style=st.sampled_from(["json", "repr", "fenced", "chatty"]))
def test_well_formed_answers_read_exactly(
    case: tuple[list[str], list[int], dict[str, list[int]]], style: str
) -> None:
    names, valid, answer = case
    text = {
        "json": json.dumps(answer),
        "repr": repr(answer),
        "fenced": "```json\n" + json.dumps(answer, indent=2) + "\n```",
        "chatty": "Looking at the marks, the answer is " + json.dumps(answer) + ".",
    }[style]
    got = parse_selection(text, names, valid)
    assert got.marks == answer
    assert got.problems == []


@FUZZ
@given(text=st.one_of(st.text(max_size=300), near_json()))
def test_parse_names_never_raises(text: str) -> None:
    out = parse_names(text)
    assert isinstance(out, list) and len(out) <= MAX_NAMES
    assert all(isinstance(n, str) and n and n == n.lower() for n in out)
    assert len(out) == len(set(out))


@FUZZ
@given(names=st.lists(st.sampled_from(POOL), min_size=1, max_size=4, unique=True), fenced=st.booleans())
def test_parse_names_reads_lists_exactly(names: list[str], fenced: bool) -> None:
    text = json.dumps(names)
    assert parse_names(f"```json\n{text}\n```" if fenced else text) == names


# --------------------------------------------------------------------------------------------- time bounds
# A looping VLM writes tens of thousands of the same character. The parser must stay linear: the target is
# < 50 ms for 50,000 characters (`obeyed bench parse` prints the medians); the bound asserted here is 1 s,
# twenty times the target, in CPU time, so it only catches super-linear behaviour (which took minutes on
# these inputs) and not a busy machine.
LONG = 50_000
SLOW_S = 1.0
DEGENERATE = ["*", " ", "{", "[", "'", '"', "{a", "a ", "a:", "{x,", "x\n", "- *", "1", ": ", "{'", "\\", "`"]


def _worst_call_s(text: str) -> float:
    import time

    worst = 0.0
    for fn in (lambda: parse_selection(text, NAMES, VALID), lambda: parse_names(text)):
        t = time.thread_time()  # CPU time of this thread: other processes on a shared machine do not count
        fn()
        worst = max(worst, time.thread_time() - t)
    return worst


@pytest.mark.parametrize("unit", DEGENERATE)
@pytest.mark.parametrize("tail", ["", "!", "}", ": [1]"])
def test_degenerate_answers_parse_in_linear_time(unit: str, tail: str) -> None:
    text = (unit * (LONG // len(unit)))[: LONG - len(tail)] + tail
    assert _worst_call_s(text) < SLOW_S, f"{unit!r} x {LONG} + {tail!r}"


_CHUNK = st.text(alphabet=st.sampled_from(list("*- \n\t{}[]:,'\"#`ab1.=>")), min_size=1, max_size=6)


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(chunks=st.lists(_CHUNK, min_size=1, max_size=3), head=st.sampled_from(["", "{", "```json\n", "ketchup bottle"]))
def test_repetitive_answers_fuzzed_for_time(chunks: list[str], head: str) -> None:
    """Degenerate answers of every shape a loop produces: one to three short chunks repeated to 50,000 chars."""
    unit = "".join(chunks)
    text = head + unit * ((LONG - len(head)) // len(unit))
    assert _worst_call_s(text) < SLOW_S, f"{unit!r} repeated after {head!r}"
    _check_invariants(text, NAMES, VALID)
