"""One episode engine: the typed episode record (`EpisodeMeta`, `Outcome`) and the `EpisodeRunner`.

Sits above the sim (it drives a world, a policy and an optional grounding) and below recording,
evaluation and the studio, which all drive the same runner.
"""
