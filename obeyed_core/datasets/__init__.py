"""Bring your own robot data: LeRobot datasets (v2.1, v3.0) and other tools' MCAP recordings as episode
sources the studio, the grounding batch and the exporters use like recorded episodes."""

from obeyed_core.datasets.lerobot import LeRobotEpisode, LeRobotFolder
from obeyed_core.datasets.mapping import Mapping, Sidecar, sidecar_path
from obeyed_core.datasets.source import DatasetError, EpisodeSource

__all__ = ["DatasetError", "EpisodeSource", "LeRobotEpisode", "LeRobotFolder", "Mapping", "Sidecar", "sidecar_path"]
