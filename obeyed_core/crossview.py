"""The wrist-view (cross-view) matchers and the one default, in a module without imports so the command
line reads them to build its flags without loading the pipeline (or numpy).

"vlm" is the paper's matcher (masked reference crops + the wrist set-of-mark in one prompt); "geometric"
lifts the base selection with depth and projects it into the wrist camera (no VLM call). Every command and
the library default to "vlm"; the studio alone uses "geometric" (app/studio.py says why).
"""

from __future__ import annotations

from typing import Literal

Crossview = Literal["vlm", "geometric"]
CROSSVIEWS: tuple[Crossview, Crossview] = ("vlm", "geometric")
DEFAULT_CROSSVIEW: Crossview = "vlm"
