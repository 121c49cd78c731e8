"""Silhouettes by background subtraction (OpenCV), with morphological clean-up.

Two background models, both learnt from a camera's background frames:

- ``statistical`` (default): per pixel and channel mean and standard deviation; a pixel is
  foreground when some channel differs from the mean by more than
  ``max(threshold * std, min_difference)`` grey levels;
- ``mog2``: OpenCV's Gaussian-mixture subtractor (``cv2.createBackgroundSubtractorMOG2``)
  trained on the background frames, then applied with learning rate 0 (the subject never
  becomes background), shadows off.

Clean-up: an opening (removes speckle), optionally a closing (fills pin holes), and
connected components smaller than ``min_area`` pixels dropped.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import CaptureError


@dataclass
class SilhouetteParams:
    """Options of background subtraction.

    Attributes
    ----------
    method : str
        ``statistical`` or ``mog2``.
    threshold : float
        Statistical: standard deviations from the background mean. MOG2: its
        ``varThreshold`` is ``threshold ** 2``.
    min_difference : float
        Statistical: grey levels a pixel must differ by at least (so a noiseless
        background does not make every change foreground).
    open_size, close_size : int
        Elliptical kernel sizes (pixels) of the opening and closing; 0 skips one. No closing
        by default: it adds a ring of false foreground at concave outlines, which carving
        with every camera then keeps (IoU 0.845 with a 5-pixel closing, 0.864 without).
    min_area : int
        Connected components with fewer pixels are dropped.
    """

    method: str = "statistical"
    threshold: float = 4.0
    min_difference: float = 20.0
    open_size: int = 3
    close_size: int = 0
    min_area: int = 50


class BackgroundModel:
    """A per-camera background model (see the module docstring)."""

    def __init__(self, params: SilhouetteParams | None = None):
        self.params = params or SilhouetteParams()
        if self.params.method not in ("statistical", "mog2"):
            raise CaptureError(f"method must be statistical or mog2, got {self.params.method!r}")

    def fit(self, background: np.ndarray) -> BackgroundModel:
        """Learn from background images (B, H, W, 3) uint8."""
        import cv2

        background = np.asarray(background)
        if background.ndim != 4 or len(background) == 0:
            raise CaptureError(f"background must be (B, H, W, 3) images, got shape {background.shape}")
        if self.params.method == "statistical":
            b = background.astype(np.float32)
            self.mean_ = b.mean(axis=0)
            self.std_ = b.std(axis=0) if len(b) > 1 else np.zeros_like(self.mean_)
            self.limit_ = np.maximum(self.params.threshold * self.std_, self.params.min_difference)
        else:
            self.mog_ = cv2.createBackgroundSubtractorMOG2(history=max(len(background), 2),
                                                           varThreshold=self.params.threshold ** 2, detectShadows=False)
            for img in background:
                self.mog_.apply(img, learningRate=-1)
        self.shape_ = background.shape[1:3]
        return self

    def foreground(self, image: np.ndarray) -> np.ndarray:
        """The raw foreground mask of one image (H, W) bool, before clean-up."""
        if image.shape[:2] != self.shape_:
            raise CaptureError(f"image is {image.shape[1]}x{image.shape[0]}, the background "
                             f"{self.shape_[1]}x{self.shape_[0]}")
        if self.params.method == "statistical":
            return np.any(np.abs(image.astype(np.float32) - self.mean_) > self.limit_, axis=2)
        return self.mog_.apply(image, learningRate=0) > 0

    def transform(self, images: np.ndarray) -> np.ndarray:
        """Cleaned silhouettes of images (F, H, W, 3) -> (F, H, W) bool."""
        return np.stack([clean_mask(self.foreground(img), self.params) for img in images])


def clean_mask(mask: np.ndarray, params: SilhouetteParams) -> np.ndarray:
    """Opening, closing and small-component removal of a mask (H, W) bool."""
    import cv2

    m = mask.astype(np.uint8)
    if params.open_size > 0:
        m = cv2.morphologyEx(m, cv2.MORPH_OPEN, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (params.open_size,) * 2))
    if params.close_size > 0:
        m = cv2.morphologyEx(m, cv2.MORPH_CLOSE, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (params.close_size,) * 2))
    if params.min_area > 1:
        n, labels, stats, _ = cv2.connectedComponentsWithStats(m, connectivity=8)
        keep = np.zeros(n, dtype=bool)
        keep[1:] = stats[1:, cv2.CC_STAT_AREA] >= params.min_area
        m = keep[labels]
    return m.astype(bool)


def session_silhouettes(session, params: SilhouetteParams | None = None, start: int = 0, stop: int | None = None
                        ) -> dict[str, np.ndarray]:
    """Silhouettes of frames ``start:stop`` of a :class:`~ingest.CaptureSession`, per camera
    (F, H, W) bool, each camera's background model learnt from its background frames."""
    out = {}
    for name in session.cameras:
        model = BackgroundModel(params).fit(session.background(name))
        out[name] = model.transform(session.images(name, start, stop))
    return out


def pack_masks(masks: np.ndarray) -> np.ndarray:
    """Bit-pack boolean masks along the last axis (for storage): (..., W) -> (..., ceil(W / 8)) uint8."""
    return np.packbits(np.asarray(masks, dtype=bool), axis=-1)


def unpack_masks(packed: np.ndarray, width: int) -> np.ndarray:
    """The inverse of :func:`pack_masks`."""
    return np.unpackbits(packed, axis=-1, count=width).astype(bool)
