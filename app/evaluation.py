"""The Evaluation tab: list the `obeyed eval paper` reports under a folder, show one, open its failed episodes.

A report is a folder with results.json (see obeyed_core.eval.report). The tab shows its header, every table
of the report (ours beside the paper's figures), its plots, and the failure list; "Open episode" hands the
failed episode's recording and frame to `open_episode` (the studio wires it to the rollout browser), or,
without one, shows the path and frame to open by hand.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import viser

from app.gui_values import set_value
from obeyed_core.eval.report import list_reports, load_report

NO_REPORT = "(no reports yet)"
NO_FAILURE = "(no failures)"
OpenEpisode = Callable[[Path, int], Any]
#: The reports folder the studio lists by default: this folder's name beside the episodes folder.
EVAL_DIR_NAME = "evaluations"


def default_eval_dir(episodes_dir: Path) -> Path:
    """`evaluations` beside the episodes folder, so `obeyed eval paper --out evaluations/NAME` shows up."""
    return Path(episodes_dir).resolve().parent / EVAL_DIR_NAME


def open_in_rollouts(rollouts: Any, path: Path, frame: int) -> None:
    """Open `path` in the rollout browser (app.rollouts.RolloutBrowser) with its timeline at `frame`."""
    rollouts.open(path)
    frame = max(0, min(int(frame), int(rollouts.slider.max)))
    if int(rollouts.slider.value) == frame:
        rollouts.show(frame)
    else:
        set_value(rollouts.slider, frame)  # the slider's callback draws the frame


def sections_markdown(sections: list[dict]) -> str:
    """The report's tables as markdown (no images: the tab shows the plots as images)."""
    lines: list[str] = []
    for sec in sections:
        head = sec["header"]
        lines += [f"#### {sec['title']}", f"*Paper: {sec['source']}*", "",
                  "| " + " | ".join(str(h) or " " for h in head) + " |", "|" + "---|" * len(head)]
        lines += ["| " + " | ".join(str(c) for c in [*row, *["-"] * (len(head) - len(row))]) + " |"
                  for row in sec["rows"]]
        lines.append("")
    return "\n".join(lines)


def failure_label(f: dict) -> str:
    return f"{f['cell_id']} #{f['episode']} (seed {f['seed']})"


class EvaluationTab:
    """The "Evaluation" tab.

    Args:
        server: the studio's viser server.
        reports_dir: the folder searched (recursively) for report folders.
        tabs: the tab group to add the tab to.
        open_episode: called with (recording path, frame) by "Open episode"; None shows the path instead.
    """

    def __init__(self, server: viser.ViserServer, reports_dir: Path, tabs: viser.GuiTabGroupHandle,
                 open_episode: OpenEpisode | None = None) -> None:
        self.server = server
        self.reports_dir = Path(reports_dir)
        self.open_episode = open_episode
        self.report: dict | None = None
        self._images: list[viser.GuiImageHandle] = []
        gui = server.gui
        with tabs.add_tab("Evaluation", viser.Icon.CHART_BAR):
            self.report_dd = gui.add_dropdown("Report", [NO_REPORT], initial_value=NO_REPORT)
            refresh = gui.add_button("Refresh reports", icon=viser.Icon.REFRESH)
            self.header_md = gui.add_markdown("*Pick a report (`obeyed eval paper --out DIR`).*")
            self.failure_dd = gui.add_dropdown("Failed episode", [NO_FAILURE], initial_value=NO_FAILURE)
            self.open_btn = gui.add_button("Open episode", icon=viser.Icon.PLAYER_PLAY, disabled=True)
            self.failure_md = gui.add_markdown("")
            self.tables_md = gui.add_markdown("")
            self._plot_folder = gui.add_folder("Plots")

        @refresh.on_click
        def _(_e: viser.GuiEvent) -> None:
            self.refresh()

        @self.report_dd.on_update
        def _(_e: viser.GuiEvent) -> None:
            if self.report_dd.value != NO_REPORT:
                self.show(self.reports_dir / self.report_dd.value)

        @self.failure_dd.on_update
        def _(_e: viser.GuiEvent) -> None:
            self._describe_failure()

        @self.open_btn.on_click
        def _(_e: viser.GuiEvent) -> None:
            self.open_selected()

        self.refresh()

    def refresh(self) -> list[str]:
        """Re-read the report list (newest first); keeps the selection when it still exists."""
        rows = list_reports(self.reports_dir) if self.reports_dir.is_dir() else []
        names = [r["name"] for r in sorted(rows, key=lambda r: r["created"], reverse=True)]
        keep = self.report_dd.value
        self.report_dd.options = names or [NO_REPORT]
        if keep in names:
            set_value(self.report_dd, keep)
        return names

    def show(self, folder: Path) -> dict | None:
        """Load one report and show its header, tables, plots and failures."""
        try:
            rep = load_report(folder)
        except (OSError, ValueError) as e:
            self.header_md.content = f"**Cannot open** `{folder}`: {e}"
            return None
        self.report = rep
        self.header_md.content = f"**{folder.name}**: {rep['header']}"
        self.tables_md.content = sections_markdown(rep["sections"])
        labels = [failure_label(f) for f in rep["failures"]]
        self.failure_dd.options = labels or [NO_FAILURE]
        set_value(self.failure_dd, self.failure_dd.options[0])
        self.open_btn.disabled = not labels
        self._describe_failure()
        self._show_plots(rep["plots"])
        return rep

    def _selected(self) -> dict | None:
        if self.report is None:
            return None
        return next((f for f in self.report["failures"] if failure_label(f) == self.failure_dd.value), None)

    def _describe_failure(self) -> None:
        f = self._selected()
        self.failure_md.content = "" if f is None else (
            f"{f['instruction']}: **{f['reason']}**  \n`{f['recording_path']}` at frame {f['frame']}")

    def open_selected(self) -> tuple[Path, int] | None:
        """Hand the selected failed episode (recording, frame) to `open_episode`."""
        f = self._selected()
        if f is None:
            return None
        path, frame = Path(f["recording_path"]), int(f["frame"])
        if self.open_episode is None:
            self.failure_md.content += "  \n*No rollout browser attached: open the path above in the Rollouts tab.*"
        else:
            try:
                self.open_episode(path, frame)
                self.failure_md.content += f"  \n*Opened in the Rollouts tab at frame {frame}.*"
            except Exception as e:  # a missing or broken recording: say so in the tab, keep the studio up
                self.failure_md.content = f"**Cannot open** `{path}`: {type(e).__name__}: {e}"
        return path, frame

    def _show_plots(self, plots: list[Path]) -> None:
        for img in self._images:
            img.remove()
        self._images = []
        with self._plot_folder:
            for p in plots:
                bgr = cv2.imread(str(p))
                if bgr is not None:
                    rgb = np.ascontiguousarray(bgr[:, :, ::-1])
                    self._images.append(self.server.gui.add_image(rgb, label=p.stem, format="png"))
