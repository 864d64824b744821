"""Abstention is scored the same for every policy, through the CLI and through the episode runner.

For a scenario whose target is absent the correct behaviour is to abstain; an episode that abstains is a
success, one that does not is a failure. Each policy reports abstention through its typed `status`, so
the judge never has to guess where a backend keeps it.
"""

from __future__ import annotations

import json
from typing import Any

import numpy as np
import pytest
from test_openpi_client import OpenpiStyleServer

from obeyed_core import cli
from obeyed_core.cli import common  # noqa: F401  (cli.common is patched below)

pytestmark = [pytest.mark.sim, pytest.mark.timeout(300)]


def _hold(obs: dict[str, Any]) -> dict[str, Any]:
    """An openpi server that always answers: a chunk that keeps the arm where it is."""
    q = np.concatenate([obs["joints"], [0.0]]).astype(np.float32)
    return {"actions": np.tile(q, (50, 1))}


@pytest.fixture
def shared_world(sim_world, monkeypatch):  # noqa: ANN001, ANN201
    monkeypatch.setattr(cli.common, "world", lambda args: sim_world)
    return sim_world


def _demo(capsys, policy: str, scenario: str = "absent") -> dict:  # noqa: ANN001
    assert cli.main(["sim", "demo", "--scenario", scenario, "--episodes", "1", "--seed", "0",
                     "--policy", policy, "--max-steps", "25"]) == 0
    return json.loads(capsys.readouterr().out.strip().splitlines()[-1])


def test_cli_scores_an_openpi_abstention_as_success(shared_world, capsys) -> None:  # noqa: ANN001
    with OpenpiStyleServer(_hold, metadata={"action_horizon": 50}) as srv:
        res = _demo(capsys, f"openpi:127.0.0.1:{srv.port}")
        assert srv.requests == []  # grounding rejected the instruction: the server was never asked
    assert res["successes"] == 1


@pytest.mark.parametrize("policy", ["expert", "grounded-geometric"])
def test_cli_scores_abstention_as_success(shared_world, capsys, policy: str) -> None:  # noqa: ANN001
    assert _demo(capsys, policy)["successes"] == 1


def _runner_outcome(world, spec: str):  # noqa: ANN001, ANN202
    from obeyed_core.episode.runner import EpisodeRunner, build_policy
    from obeyed_core.pipeline import GrounderConfig, PerceptionGrounder
    from obeyed_core.sim.scenarios import sample_scenario

    policy = build_policy(spec)
    grounder = PerceptionGrounder(segmenter="sim", vlm="oracle", depth="sim",
                                  config=GrounderConfig(crossview="geometric"))
    try:
        runner = EpisodeRunner(world, sample_scenario("absent", seed=1), policy, grounding=grounder, max_steps=25)
        return runner.run(), policy.status
    finally:
        policy.close()
        grounder.close()


@pytest.mark.parametrize("spec", ["expert", "grounded-geometric", "openpi"])
def test_runner_scores_abstention_as_success_for_every_policy(sim_world, spec: str) -> None:  # noqa: ANN001
    with OpenpiStyleServer(_hold, metadata={"action_horizon": 50}) as srv:
        full = f"openpi:127.0.0.1:{srv.port}" if spec == "openpi" else spec
        outcome, status = _runner_outcome(sim_world, full)
    assert status.done and status.abstained
    assert outcome.success and outcome.abstained and outcome.ended_by == "policy done", outcome
    assert outcome.steps == 1 and not outcome.cut_at_limit
