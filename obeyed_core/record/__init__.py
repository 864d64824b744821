"""MCAP episode recording (Foxglove schemas), reading and the episode catalog.

    with EpisodeRecorder("episodes/ep0.mcap", {"scenario": "distractors", "seed": 0, ...}) as rec:
        rec.add_step(t, obs, grounded, action)
        rec.finish({"success": True, "abstained": False, "reason": ""})
    ep = EpisodeReader("episodes/ep0.mcap"); ep.frame(0).base.rgb
    list_episodes("episodes"); check_episode("episodes/ep1.mcap.part", recover=True)
"""

from obeyed_core.record.catalog import CheckReport, EpisodeSummary, check_episode, list_episodes
from obeyed_core.record.reader import CorruptEpisode, EpisodeFrame, EpisodeReader, RecordedView
from obeyed_core.record.writer import EpisodeRecorder

__all__ = [
    "CheckReport",
    "CorruptEpisode",
    "EpisodeFrame",
    "EpisodeReader",
    "EpisodeRecorder",
    "EpisodeSummary",
    "RecordedView",
    "check_episode",
    "list_episodes",
]
