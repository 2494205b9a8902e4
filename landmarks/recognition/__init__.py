"""Place recognition compared by ``slam loops``: which place of a walk does an image show?

- :mod:`landmarks.recognition.patch`: :class:`PatchRecognizer`, the location database of the
  seeds as a recognizer of image folders (landmarks seen in consecutive views, votes between
  places, patch verification);
- :mod:`landmarks.recognition.keyframe`: :class:`KeyframeRecognizer`, pooled salient regions
  retrieved by keyframe and verified by the affine consistency of their local frames;
- :mod:`landmarks.recognition.bow`: :class:`OrbBowRecognizer`, the ORB + DBoW2-style baseline;
- :mod:`landmarks.recognition.spatial`, :mod:`landmarks.recognition.camera_mask`: the
  keyframe recognizer's spatial checks and its mask of the camera's fixed pixels;
- :mod:`landmarks.recognition.registry`: the methods by name, and which command uses which.

Every recognizer answers :class:`PlaceAnswer`.  The names below are imported on first use, so
that importing this package stays cheap.
"""

from __future__ import annotations

import importlib

from landmarks.recognition.place import PlaceAnswer

_LAZY = {
    "PatchRecognizer": "landmarks.recognition.patch",
    "PatchRecognizerConfig": "landmarks.recognition.patch",
    "KeyframeRecognizer": "landmarks.recognition.keyframe",
    "KeyframeRecognizerConfig": "landmarks.recognition.keyframe",
    "OrbBowRecognizer": "landmarks.recognition.bow",
    "OrbBowConfig": "landmarks.recognition.bow",
    "METHODS": "landmarks.recognition.registry",
    "Recognizer": "landmarks.recognition.registry",
}

__all__ = ["PlaceAnswer", *_LAZY]


def __getattr__(name: str):
    try:
        module = _LAZY[name]
    except KeyError:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}") from None
    return getattr(importlib.import_module(module), name)
