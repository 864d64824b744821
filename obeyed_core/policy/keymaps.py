"""Observation key maps: how a grounded observation becomes the request dict an openpi server expects.

An openpi policy server applies the input transform of the config it was trained with (`UR5Inputs`,
`LiberoInputs`, `DroidInputs`, ...), and those read fixed keys. A key map names them, so one client serves
any of these layouts; the images are always the grounded views (masked colorized depth or masked RGB), never
the raw camera frames: that is the point of OBEYED (paper §V).

Presets (read from openpi's examples; docs/platform-notes.md, openpi wire protocol):
- "ur5": openpi's UR5 example (`examples/ur5/README.md`, `UR5Inputs`): `base_rgb`, `wrist_rgb`, `joints` (6),
  `gripper` (1), `prompt`. It is the layout closest to ours: a 6-joint UR arm with a parallel gripper.
- "libero": `examples/libero/main.py`: `observation/image`, `observation/wrist_image`, `observation/state`,
  `prompt`. LIBERO's own state is 8-d end-effector pose + finger positions; we send our 7-d q (6 joints +
  gripper) there, which is what a model fine-tuned with the LIBERO config on our LeRobot export expects.
- "droid": `examples/droid/main.py`: `observation/exterior_image_1_left`, `observation/wrist_image_left`,
  `observation/joint_position` (7: DROID's Franka has 7 joints), `observation/gripper_position` (1), `prompt`.
  Our arm has 6 joints, so the joint vector is padded with one trailing zero to length 7 (a 7th joint
  that never moves); the gripper is 0 open .. 1 closed, DROID's convention too.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from obeyed_core.geometry.resize import POLICY_IMAGE_SIZE, resize_with_pad
from obeyed_core.types import GroundedObservation, Observation

#: Our proprioception (types.Observation.q): six joint angles (rad) + binary gripper.
NUM_JOINTS = 6


@dataclass(frozen=True)
class KeyMap:
    """Which request keys carry which part of the observation. A key left None is not sent.

    Args:
        name: Preset name, shown in `info` and errors.
        base_image: Key of the base (over-the-shoulder) grounded image, 224x224x3 uint8.
        wrist_image: Key of the wrist grounded image, 224x224x3 uint8.
        prompt: Key of the instruction string.
        state: Key of the full 7-d state (6 joints + gripper), float32.
        joints: Key of the joint angles alone, float32, zero-padded at the end to `joints_dim`.
        joints_dim: Length of the `joints` vector the model was trained with (>= 6).
        gripper: Key of the gripper alone, float32 shape (1,).
        image_size: (height, width) the images are resized with pad to.
    """

    name: str
    base_image: str
    wrist_image: str
    prompt: str = "prompt"
    state: str | None = None
    joints: str | None = None
    joints_dim: int = NUM_JOINTS
    gripper: str | None = None
    image_size: tuple[int, int] = POLICY_IMAGE_SIZE

    def __post_init__(self) -> None:
        if self.state is None and self.joints is None:
            raise ValueError(f"key map {self.name!r}: needs a `state` or a `joints` key")
        if self.joints_dim < NUM_JOINTS:
            raise ValueError(f"key map {self.name!r}: joints_dim {self.joints_dim} < {NUM_JOINTS} arm joints")
        keys = [k for k in (self.base_image, self.wrist_image, self.prompt, self.state, self.joints, self.gripper)
                if k is not None]
        if len(set(keys)) != len(keys):
            raise ValueError(f"key map {self.name!r}: duplicate keys {keys}")

    @property
    def keys(self) -> tuple[str, ...]:
        """Every key a request built with this map holds."""
        return tuple(k for k in (self.base_image, self.wrist_image, self.state, self.joints, self.gripper,
                                 self.prompt) if k is not None)


KEYMAPS: dict[str, KeyMap] = {
    "ur5": KeyMap(name="ur5", base_image="base_rgb", wrist_image="wrist_rgb", joints="joints", gripper="gripper"),
    "libero": KeyMap(name="libero", base_image="observation/image", wrist_image="observation/wrist_image",
                     state="observation/state"),
    "droid": KeyMap(name="droid", base_image="observation/exterior_image_1_left",
                    wrist_image="observation/wrist_image_left", joints="observation/joint_position",
                    joints_dim=7, gripper="observation/gripper_position"),
}


def get_keymap(keymap: str | KeyMap) -> KeyMap:
    """A preset by name (or a KeyMap passed through)."""
    if isinstance(keymap, KeyMap):
        return keymap
    try:
        return KEYMAPS[keymap]
    except KeyError:
        raise ValueError(f"unknown key map {keymap!r}: expected one of {', '.join(sorted(KEYMAPS))}") from None


def convert_to_uint8(image: np.ndarray) -> np.ndarray:
    """Float images in ~[0, 1] -> uint8, as current openpi's image_tools.convert_to_uint8: clipped first, so
    out-of-range pixels saturate instead of wrapping around (openpi-client 0.1.2 still wraps)."""
    if np.issubdtype(image.dtype, np.floating):
        image = (255 * np.clip(image, 0.0, 1.0)).astype(np.uint8)
    return image


def _policy_image(view_image: np.ndarray, size: tuple[int, int], what: str) -> np.ndarray:
    image = convert_to_uint8(np.asarray(view_image))
    if image.ndim != 3 or image.shape[2] != 3:
        raise ValueError(f"{what}: expected an H x W x 3 image, got shape {image.shape}")
    if image.dtype != np.uint8:
        raise ValueError(f"{what}: expected uint8 pixels, got {image.dtype}")
    return np.ascontiguousarray(resize_with_pad(image, *size))


def build_observation(keymap: str | KeyMap, grounded: GroundedObservation, obs: Observation,
                      instruction: str) -> dict[str, Any]:
    """The request dict for one openpi `infer` call.

    Images are the grounded views' `policy_image` (already openpi's 224x224 resize-with-pad; resized here
    only if a view comes in another size); state vectors are float32 built from `obs.q`.
    """
    km = get_keymap(keymap)
    q = np.asarray(obs.q, dtype=np.float64).reshape(-1)
    if q.shape != (NUM_JOINTS + 1,):
        raise ValueError(f"observation q must have {NUM_JOINTS + 1} values (6 joints + gripper), got {q.shape}")
    out: dict[str, Any] = {
        km.base_image: _policy_image(grounded.base.policy_image, km.image_size, "base policy_image"),
        km.wrist_image: _policy_image(grounded.wrist.policy_image, km.image_size, "wrist policy_image"),
    }
    if km.state is not None:
        out[km.state] = q.astype(np.float32)
    if km.joints is not None:
        joints = np.zeros(km.joints_dim, np.float32)
        joints[:NUM_JOINTS] = q[:NUM_JOINTS]
        out[km.joints] = joints
    if km.gripper is not None:
        out[km.gripper] = q[NUM_JOINTS:].astype(np.float32)
    out[km.prompt] = str(instruction)
    return out
