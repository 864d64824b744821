"""Turn whatever a VLM wrote into mark ids per object name, or a list of names, without ever raising.

VLMs wrap answers in ```json fences, answer Python dicts instead of JSON, drop quotes, leave trailing commas,
get cut off by the token limit, say "mark 3", or rename the objects slightly. The
grounding step must still get a usable, consistent answer, and the user must see what was wrong: every
repair or dropped item is noted in `problems`.

Why one module of ~400 lines: it is one forgiving parser; its repairs (fences, Python dicts, cut-off JSON,
loose lines, renamed names) are tried in order by its two entry points and share one list of problems and one
name matching.
"""

from __future__ import annotations

import ast
import difflib
import json
import re
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any

MAX_TEXT = 50_000  # answers are a few hundred tokens; bound the work on pathological input
MAX_NAMES = 8  # an instruction needs two or three objects; more is chatter
MAX_ITEMS = 200  # list items read when looking for names (a looping answer repeats one item thousands of times)
#: Python-literal answers are read with ast.literal_eval only up to this length: CPython's parser takes
#: ~0.1 s on 20,000 characters, and a real {name: [marks]} answer is a few hundred. Longer text still
#: goes through JSON, the repair and the key: value reading.
MAX_LITERAL = 4_000
MAX_REPAIR = 8_000  # near-JSON repaired up to this length (a {name: [marks]} answer is a few hundred)
MAX_DEPTH = 32  # brackets nested deeper than this are not a {name: [marks]} answer

_THINK_RE = re.compile(r"<think>.*?(?:</think>|$)", re.DOTALL | re.IGNORECASE)
_FENCE_RE = re.compile(r"```[ \t]*[A-Za-z0-9_+-]*[ \t]*\n?(.*?)(?:```|$)", re.DOTALL)
_INT_RE = re.compile(r"(?<!\d)\d{1,6}(?!\d)")
_ARTICLE_RE = re.compile(r"^(?:the|a|an)\s+")
_ID_KEYS = ("marks", "mark", "mark_ids", "ids", "id", "mark_id", "regions", "region", "indices", "index")
_NAME_KEYS = ("name", "object", "label", "object_name", "item")
_ABSENT_WORDS = ("none", "null", "absent", "not present", "not visible", "not found", "n/a")


@dataclass
class ParsedSelection:
    """Mark ids per requested name (every requested name present; [] = absent), and what had to be fixed."""

    marks: dict[str, list[int]]
    raw: str
    problems: list[str] = field(default_factory=list)


def parse_selection(text: str, names: list[str], valid_ids: Iterable[int]) -> ParsedSelection:
    """Read a ``{name: [mark ids]}`` answer. Never raises.

    Guarantees: keys are exactly the requested names (deduplicated, in order), ids are in `valid_ids`,
    no id appears under two names (the first name in `names` order keeps it).
    """
    raw = text if isinstance(text, str) else ("" if text is None else str(text))
    wanted = _dedupe([n for n in names if isinstance(n, str)])
    try:
        valid = {int(v) for v in valid_ids}
    except Exception:
        valid = set()
    problems: list[str] = []
    try:
        return _assign(_selection_pairs(raw[:MAX_TEXT], problems), wanted, valid, raw, problems)
    except Exception as e:  # the last guard: the steps are written not to raise
        return ParsedSelection(
            {n: [] for n in wanted}, raw, [f"could not read the answer ({type(e).__name__})"]
        )


def parse_names(text: str) -> list[str]:
    """Read a JSON list of object names (lower-cased, articles dropped, deduplicated). Never raises."""
    raw = text if isinstance(text, str) else ("" if text is None else str(text))
    try:
        return _names(raw[:MAX_TEXT])
    except Exception:
        return []


# ---------------------------------------------------------------------------------------------- selection


def _selection_pairs(text: str, problems: list[str]) -> list[tuple[str, Any]]:
    """(key, value) pairs from the answer, by decreasing strictness."""
    body = _unwrap(text, "{")
    # A dict answer, or a list one: [{"name": ..., "marks": [...]}, ...] / [["name", [...]], ...].
    brackets = [("{", "}"), ("[", "]")]
    if -1 < body.find("[") < body.find("{"):
        brackets.reverse()
    for open_ch, close_ch in brackets:
        for cand in _candidates(body, open_ch, close_ch):
            obj = _load(cand)
            pairs = _pairs_of(obj) if isinstance(obj, dict | list) else None
            if pairs or (pairs is not None and isinstance(obj, dict)):
                return pairs
    # Not loadable: pick "key: value" pairs out of the braces, then out of lines.
    for cand in _candidates(body, "{", "}"):
        pairs = _regex_pairs(cand)
        if pairs:
            problems.append("answer is not valid JSON or Python; read key: value pairs from it")
            return pairs
    pairs = _line_pairs(body)
    if pairs:
        problems.append("answer has no {...}; read 'name: marks' lines from it")
        return pairs
    problems.append("no {name: [marks]} found in the answer")
    return []


def _pairs_of(obj: Any, depth: int = 0) -> list[tuple[str, Any]] | None:
    if isinstance(obj, dict):
        name = next((obj[k] for k in _NAME_KEYS if isinstance(obj.get(k), str)), None)
        if name is not None and any(k in obj for k in _ID_KEYS):
            return [(name, next(obj[k] for k in _ID_KEYS if k in obj))]
        pairs = [(str(k), v) for k, v in obj.items()]
        # {"objects": {...}}: one wrapper key around the real dict (but {"ketchup": {"marks": [3]}} is not).
        if len(pairs) == 1 and isinstance(pairs[0][1], dict) and depth < 3:
            inner = _pairs_of(pairs[0][1], depth + 1)
            if inner and not any(k.lower() in _ID_KEYS for k, _ in inner):
                return inner
        return pairs
    if isinstance(obj, list):
        out: list[tuple[str, Any]] = []
        for item in obj:
            if isinstance(item, dict):
                out.extend(_pairs_of(item, depth + 1) or [])
            elif isinstance(item, list | tuple) and len(item) == 2 and isinstance(item[0], str):
                out.append((item[0], item[1]))
            else:
                return None
        return out
    return None


# A key: quoted, or a short name. The name runs possessively (`{0,60}+`, no backtracking into it; "-" stops
# it only before ">" so "name -> 3" still reads), so each start position costs at most 61 steps.
_QKEY = r"\"[^\"\n]*\"|'[^'\n]*'"
_UKEY = r"[A-Za-z_](?:[\w '.]|-(?!>)){0,60}+"
_KEY = rf"(?P<key>{_QKEY}|{_UKEY})"
# Inside braces a name starts only where a run of name characters starts: one start per run keeps a
# 50,000-letter run at 61 steps instead of 61 per letter.
_REGEX_PAIR_RE = re.compile(
    rf"(?P<key>{_QKEY}|(?<![\w \-'.]){_UKEY})" + r"\s*+:\s*+(?P<val>\[[^\]\[{}]*\]?|\"[^\"]*\"|'[^']*'|[^,{}\n]*)"
)
# Possessive runs (`*+`) and no two adjacent quantifiers over the same characters: on 50,000 `*` or spaces
# a backtracking split of one run between two quantifiers is quadratic (minutes); these are linear.
_LINE_PAIR_RE = re.compile(r"^[\s\-*•\d.)]*+" + _KEY + r"[\s*]*+(?::|=|->|→)\s*(?P<val>.*)$")


def _regex_pairs(text: str) -> list[tuple[str, Any]]:
    return [(m.group("key").strip("\"' "), m.group("val")) for m in _REGEX_PAIR_RE.finditer(text)]


def _line_pairs(text: str) -> list[tuple[str, Any]]:
    out = []
    for line in text.splitlines()[:200]:
        m = _LINE_PAIR_RE.match(line)
        if m and m.group("key").strip("\"' "):
            out.append((m.group("key").strip("\"' "), m.group("val")))
    return out


def _assign(
    pairs: list[tuple[str, Any]], wanted: list[str], valid: set[int], raw: str, problems: list[str]
) -> ParsedSelection:
    norms = [_norm(n) for n in wanted]
    got: dict[int, list[int]] = {}
    for key, value in pairs[:500]:
        idx = _match_key(key, norms)
        if idx is None:
            problems.append(f"ignored {key[:60]!r}: not one of the requested names")
            continue
        if _norm(key) != norms[idx]:
            problems.append(f"read {key[:60]!r} as {wanted[idx]!r}")
        ids = _ids(value)
        bad = [i for i in ids if i not in valid]
        if bad:
            problems.append(f"{wanted[idx]!r}: dropped marks {bad[:10]} (valid marks: {sorted(valid)[:50]})")
        if idx in got:
            problems.append(f"{wanted[idx]!r} answered twice; merged")
        got.setdefault(idx, []).extend(i for i in ids if i in valid)

    marks: dict[str, list[int]] = {}
    claimed: dict[int, str] = {}
    for idx, name in enumerate(wanted):
        if idx not in got:
            problems.append(f"no answer for {name!r}; taken as absent")
        keep: list[int] = []
        for i in got.get(idx, []):
            if i in keep:
                continue
            if i in claimed:
                problems.append(f"mark {i} claimed by {claimed[i]!r} and {name!r}; kept for {claimed[i]!r}")
                continue
            claimed[i] = name
            keep.append(i)
        marks[name] = keep
    return ParsedSelection(marks, raw, problems)


def _match_key(key: str, norms: list[str]) -> int | None:
    k = _norm(key)
    if not k or not norms:
        return None
    if k in norms:
        return norms.index(k)
    close = difflib.get_close_matches(k, norms, n=1, cutoff=0.75)
    if close:
        return norms.index(close[0])
    # "ketchup" for "ketchup bottle", "mustard bottle" for "mustard": containment on word boundaries.
    inside = [i for i, n in enumerate(norms) if f" {k} " in f" {n} " or f" {n} " in f" {k} "]
    if len(inside) == 1:
        return inside[0]
    return None


def _ids(value: Any, depth: int = 0) -> list[int]:
    """Mark ids out of an answer value: 3, 3.0, "3", "mark 3", "#3, #5", [3, "4"], {"marks": [3]}, None."""
    if depth > 4 or value is None or isinstance(value, bool):
        return []
    if isinstance(value, int):
        return [value] if abs(value) < 10**6 else []
    if isinstance(value, float):
        return [int(value)] if value.is_integer() and abs(value) < 10**6 else []
    if isinstance(value, str):
        low = value.strip().lower()
        if not low or any(low.startswith(w) for w in _ABSENT_WORDS):
            return []
        return [int(s) for s in _INT_RE.findall(low)[:100]]
    if isinstance(value, dict):
        for k in _ID_KEYS:
            if k in value:
                return _ids(value[k], depth + 1)
        return [i for v in list(value.values())[:100] for i in _ids(v, depth + 1)]
    if isinstance(value, list | tuple | set | frozenset):
        return [i for v in list(value)[:100] for i in _ids(v, depth + 1)]
    return []


# -------------------------------------------------------------------------------------------------- names


def _names(text: str) -> list[str]:
    body = _unwrap(text, "[")
    for cand in _candidates(body, "[", "]"):
        obj = _load(cand)
        if isinstance(obj, list):
            out = _clean_names(_flatten_strings(obj))
            if out:
                return out
    for cand in _candidates(body, "{", "}"):
        obj = _load(cand)
        if isinstance(obj, dict):
            lists = [v for v in obj.values() if isinstance(v, list)]
            out = _clean_names(_flatten_strings(lists[0] if lists else list(obj.keys())))
            if out:
                return out
    quoted = re.findall(r"\"([^\"\n]{1,80})\"", body)
    if quoted:
        return _clean_names(quoted)
    items = re.split(r"[\n,;]+", body, maxsplit=MAX_ITEMS)[:MAX_ITEMS]
    return _clean_names([re.sub(r"^\s*(?:[-*•]|\d+[.)])\s*", "", it) for it in items])


def _flatten_strings(obj: Any, depth: int = 0) -> list[str]:
    if isinstance(obj, str):
        return [obj]
    if isinstance(obj, list | tuple) and depth < 4:
        return [s for v in obj[:100] for s in _flatten_strings(v, depth + 1)]
    if isinstance(obj, dict) and depth < 4:
        return [s for k in _NAME_KEYS if k in obj for s in _flatten_strings(obj[k], depth + 1)]
    return []


def _clean_names(items: list[str]) -> list[str]:
    out: list[str] = []
    for it in items[:MAX_ITEMS]:
        if len(it) > 4 * 60:  # a name is at most 60 characters after normalising: skip the work
            continue
        n = _norm(it)
        # Chatter ("here are the objects needed") is not a name: names are short.
        if n and len(n) <= 60 and len(n.split()) <= 6 and n not in out:
            out.append(n)
        if len(out) >= MAX_NAMES:
            break
    return out


# ------------------------------------------------------------------------------------------------ helpers


def _norm(s: str) -> str:
    s = str(s).lower().replace("_", " ")
    s = re.sub(r"[^\w\s'\-]", " ", s)
    s = re.sub(r"\s+", " ", s).strip(" '-")
    return _ARTICLE_RE.sub("", s)


def _dedupe(names: list[str]) -> list[str]:
    seen: set[str] = set()
    out = []
    for n in names:
        if n not in seen:
            seen.add(n)
            out.append(n)
    return out


def _unwrap(text: str, opener: str) -> str:
    """Drop <think> blocks, smart quotes and code fences; prefer the first fenced block holding an `opener`."""
    text = _THINK_RE.sub("", text)
    text = text.replace("\u201c", '"').replace("\u201d", '"').replace("\u2018", "'").replace("\u2019", "'")
    blocks = [m.group(1) for m in _FENCE_RE.finditer(text)]
    for b in blocks:
        if opener in b:
            return b
    return text.replace("```", "") if blocks else text


_BRACKET_RES = {
    (o, c): re.compile("[" + re.escape("\\\"'" + o + c) + "]") for o, c in (("{", "}"), ("[", "]"))
}
_CLOSER_RE = re.compile(r'[\\"{}\[\]]')


def _candidates(text: str, open_ch: str, close_ch: str) -> list[str]:
    """The outermost balanced span from the first `open_ch`, then first-to-last, then an unclosed tail."""
    start = text.find(open_ch)
    if start < 0:
        return []
    out: list[str] = []
    depth, quote, escaped_at = 0, "", -2
    # Only quotes, backslashes and the two brackets matter: jump between them (C speed over the rest).
    for m in _BRACKET_RES[(open_ch, close_ch)].finditer(text, start):
        i, c = m.start(), m.group()
        if quote:
            if escaped_at == i - 1:
                escaped_at = -2
            elif c == "\\":
                escaped_at = i
            elif c == quote:
                quote = ""
            continue
        if c in "\"'":
            quote = c
        elif c == open_ch:
            depth += 1
            if depth > MAX_DEPTH:
                break  # no answer nests this deep: only the first-to-last span and the tail are tried
        elif c == close_ch:
            depth -= 1
            if depth == 0:
                out.append(text[start : i + 1])
                break
    end = text.rfind(close_ch)
    if end > start and text[start : end + 1] not in out:
        out.append(text[start : end + 1])
    if end <= start:
        out.append(text[start:])  # cut off by the token limit: the repair closes it
    return out


def _load(s: str) -> Any | None:
    # The repair (several regex passes, one with a Python callback per quoted string) is for answers of
    # answer size; a longer span is read as JSON as is, else by the key: value reading.
    for attempt in (s, _repair(s)) if len(s) <= MAX_REPAIR else (s,):
        try:
            return json.loads(attempt)
        except Exception:
            pass
        if len(attempt) > MAX_LITERAL:
            continue
        try:
            return ast.literal_eval(attempt)
        except Exception:
            pass
    return None


def _repair(s: str) -> str:
    """Make near-JSON loadable: unquoted keys, single quotes, Python literals, trailing commas,
    and brackets left open by a truncated answer."""
    if "'" in s:
        s = re.sub(r"'((?:[^'\\\n]|\\.)*)'", lambda m: '"' + m.group(1).replace('"', '\\"') + '"', s)
    # The key runs possessively to the next stop character (it cannot hold ':'), then must meet ':'; a lazy
    # key followed by `\s*:` re-scanned every trailing space for each key length (quadratic).
    if ":" in s:
        s = re.sub(
            r"([{,]\s*+)([A-Za-z_][^\"'{}\[\]:,\n]*+):", lambda m: f'{m.group(1)}"{m.group(2).strip()}":', s
        )
    for word, lit in (("None", "null"), ("True", "true"), ("False", "false")):
        if word in s:
            s = re.sub(rf"\b{word}\b", lit, s)
    if "." in s:
        s = re.sub(r"(\d)\s*\.\s*(?=[,}\]])", r"\1", s)  # "3." cut mid-number
    s = s.rstrip().rstrip(",:")
    s += _closers(s)
    return re.sub(r",\s*([}\]])", r"\1", s) if "," in s else s


def _closers(s: str) -> str:
    stack: list[str] = []
    quote, escaped_at = "", -2
    for m in _CLOSER_RE.finditer(s):
        i, c = m.start(), m.group()
        if quote:
            if escaped_at == i - 1:
                escaped_at = -2
            elif c == "\\":
                escaped_at = i
            elif c == quote:
                quote = ""
        elif c == '"':
            quote = c
        elif c in "{[":
            stack.append("}" if c == "{" else "]")
            if len(stack) > MAX_DEPTH:
                return ""  # too deep to be an answer: left unloadable rather than closed 50,000 times
        elif c in "}]" and stack and stack[-1] == c:
            stack.pop()
    return ('"' if quote else "") + "".join(reversed(stack))
