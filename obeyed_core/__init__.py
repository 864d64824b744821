"""OBEYED-VLA perception grounding: segment, let a VLM pick the task objects, hand the policy masked depth."""

__version__ = "0.1.0"
