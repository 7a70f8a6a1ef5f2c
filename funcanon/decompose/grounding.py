"""Scene grounding: map each object phrase of a plan onto one of the scene's object names."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from funcanon.decompose.errors import DecomposeError
from funcanon.decompose.lexicon import lemma_phrase
from funcanon.text_embedding import embed

SIMILARITY_THRESHOLD = 0.5  # MiniLM cosine: kettle~teapot 0.63, kettle~cup 0.4
AMBIGUITY_MARGIN = 0.03  # two scene names this close to the best one: ask instead of guessing


class SceneGrounder:
    """Exact match, then lemma match (apples ~ apple), then the most similar name by MiniLM embedding."""

    def __init__(self, scene_objects: Sequence[str], threshold: float = SIMILARITY_THRESHOLD) -> None:
        names = [" ".join(n.lower().split()) for n in scene_objects]
        if not names or any(not n for n in names):
            raise DecomposeError("scene_objects must be non-empty names")
        self.names = list(dict.fromkeys(names))
        self.threshold = threshold
        self._lemmas = {lemma_phrase(n): n for n in self.names}

    def __call__(self, phrase: str) -> str:
        p = " ".join(phrase.lower().split())
        if p in self.names:
            return p
        if (hit := self._lemmas.get(lemma_phrase(p))) is not None:
            return hit
        sims = embed(self.names) @ embed([p])[0]
        order = np.argsort(-sims)
        best = float(sims[order[0]])
        candidates = ", ".join(self.names)
        if best < self.threshold:
            raise DecomposeError(f"'{phrase}' matches no scene object (candidates: {candidates})")
        close = [self.names[i] for i in order if best - float(sims[i]) < AMBIGUITY_MARGIN]
        if len(close) > 1:
            raise DecomposeError(f"'{phrase}' is ambiguous in the scene: {', '.join(close)}")
        return self.names[int(order[0])]
