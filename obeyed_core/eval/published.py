"""The paper's published figures (OBEYED + Pi-0 on the real UR10e), each with where it comes from in the paper.

One table of constants that the report's tables and its plots both set our rates beside; it is a module of
its own so that neither of those imports the other.
"""

from __future__ import annotations

from typing import Any

#: The paper's figures (OBEYED + Pi-0 on the real UR10e), with where each comes from in the paper.
PAPER: dict[str, dict[str, Any]] = {
    "distractors": {"source": "Fig. 'distractor objects' (fig:exp_distractor); values from Table 'Upright vs. "
                              "toppled' (tab:toppled_clutter), Upright row", "pct": {0: 93.8, 1: 92.7, 4: 85.0, 7: 79.2}},
    "absent": {"source": "Sec. 'Fine-grained language following in distracting scenes', results: ~95 % "
                         "absent-target rejection (fig:exp_absent_spatial)", "pct": 95.0},
    "spatial": {"source": "Same section: ~75 % on spatial reasoning (fig:exp_absent_spatial)", "pct": 75.0},
    "background": {"source": "Sec. 'Robustness to background changes': >= 80 % in every background "
                             "(fig:exp_bg_changes)", "pct": 80.0, "at_least": True},
    "unseen": {"source": "Table 'Ablation' (tab:ablation), full row, 4 unseen distractors", "pct": 78.0},
    "ablation": {"source": "Table 'Ablation' (tab:ablation): 4 seen distractors / spatial / 4 unseen distractors",
                 "pct": {"full": (85, 73, 78), "single-stage": (69, 43, 69), "rgb-only": (83, 70, 70),
                         "single-stage-rgb": (71, 37, 57), "none": (5, 20, 11)}},
    "runtime": {"source": "Table 'Run-time' (tab:runtime), seconds per inference call",
                "s": {"segmentation": 0.04, "grounding_per_vlm_call": 0.41, "geometric": 0.18, "policy": 0.15,
                      "cycle_sequential": 0.78, "cycle_parallel": 0.62}},
    "rollout": {"source": "Table 'Rollout time' (tab:runtime_rollout), seconds per rollout",
                "s": {"grounded": 29.83, "raw_policy": 26.45}},
}
ABLATION_COLUMNS = ("distractors-k4", "spatial", "unseen-k4")
