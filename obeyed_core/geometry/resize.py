"""openpi's `image_tools.resize_with_pad`, so the policy sees exactly what it was trained on.

Matches openpi-client (PIL, bilinear): scale by max(w / W, h / H) with int() truncation, paste the resized
image at (int((W - w') / 2), int((H - h') / 2)) on zeros, and return images already at the target size
unchanged.
"""

from __future__ import annotations

import numpy as np
from PIL import Image

#: The policy's image size (height, width): openpi's Pi-0 / Pi-0 FAST input, 224 x 224 after resize-with-pad.
POLICY_IMAGE_SIZE = (224, 224)


def resize_with_pad(image: np.ndarray, height: int = POLICY_IMAGE_SIZE[0], width: int = POLICY_IMAGE_SIZE[1]
                    ) -> np.ndarray:
    """Resize keeping the aspect ratio so the image fits height x width, zero-pad centred; uint8 in, uint8 out.

    Accepts H x W x C or a batch [..., H, W, C] like openpi.
    """
    img = np.asarray(image)
    if img.dtype != np.uint8:
        raise TypeError(f"resize_with_pad: expected uint8, got {img.dtype}")
    if img.ndim < 3:
        raise ValueError(f"resize_with_pad: expected [..., H, W, C], got shape {img.shape}")
    if img.shape[-3:-1] == (height, width):
        return img
    flat = img.reshape(-1, *img.shape[-3:])
    out = np.stack([_resize_one(im, height, width) for im in flat])
    return out.reshape(*img.shape[:-3], *out.shape[-3:])


def _resize_one(im: np.ndarray, height: int, width: int) -> np.ndarray:
    cur_h, cur_w = im.shape[:2]
    ratio = max(cur_w / width, cur_h / height)
    new_h, new_w = int(cur_h / ratio), int(cur_w / ratio)
    pil = Image.fromarray(im[..., 0] if im.shape[2] == 1 else im)
    resized = np.asarray(pil.resize((new_w, new_h), resample=Image.Resampling.BILINEAR))
    if resized.ndim == 2:
        resized = resized[..., None]
    out = np.zeros((height, width, im.shape[2]), np.uint8)
    top, left = max(0, int((height - new_h) / 2)), max(0, int((width - new_w) / 2))
    out[top : top + new_h, left : left + new_w] = resized
    return out
