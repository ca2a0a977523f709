"""Hand models and shaped skeletons for exporters, loaded once per hand and shape."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from fsglove_sdk.datamodel import HandSide
from fsglove_sdk.hand import HandModelData, load_hand_model
from fsglove_sdk.hand_stream import HandFrame

from fsglove_exporters.skeleton import Skeleton, shaped_skeleton


class HandModels:
    """Per-hand model and skeleton cache.

    Options (exporter options mapping): ``model`` — a ``HandModelData`` or a
    ``{"right": ..., "left": ...}`` mapping of them; ``mano_dir`` — a folder with the
    official MANO files. Neither: the model ``load_hand_model`` picks.
    """

    def __init__(self, options: Mapping[str, Any]) -> None:
        given = options.get("model")
        self._models: dict[HandSide, HandModelData] = {}
        if isinstance(given, HandModelData):
            self._models[HandSide.parse(given.hand)] = given
        elif isinstance(given, Mapping):
            self._models.update({HandSide.parse(k): v for k, v in given.items()})
        self._mano_dir = options.get("mano_dir")
        self._skeletons: dict[HandSide, Skeleton] = {}

    def model(self, hand: HandSide) -> HandModelData:
        """The model for ``hand`` (loaded on first use)."""
        if hand not in self._models:
            self._models[hand] = load_hand_model(hand, mano_dir=self._mano_dir)
        return self._models[hand]

    def skeleton(self, frame: HandFrame) -> Skeleton:
        """The skeleton of the frame's hand and shape; ``ValueError`` if the shape changes mid-stream."""
        skel = self._skeletons.get(frame.hand)
        if skel is None:
            skel = self._skeletons[frame.hand] = shaped_skeleton(self.model(frame.hand), frame.betas)
        elif not np.array_equal(skel.betas, np.asarray(frame.betas, dtype=float)):
            raise ValueError(
                f"hand frame seq {frame.seq} ({frame.hand.value}): betas changed mid-stream; "
                "one export holds one calibrated shape per hand"
            )
        return skel
