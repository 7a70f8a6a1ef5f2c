"""The policy's verb table (`funcanon.policy.verbs`): what MiniLM gives, one row per verb, and the refusal."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from funcanon.policy import verbs
from funcanon.schemas import VERBS


def test_the_committed_table_is_what_minilm_gives() -> None:
    built = verbs.build()
    assert list(built) == list(VERBS)
    for verb in VERBS:
        vec = verbs.verb_embedding(verb)
        assert vec.shape == (384,) and vec.dtype == np.float32
        np.testing.assert_allclose(vec, built[verb], atol=1e-5)  # float rounding on another CPU, no more
        assert abs(float(np.linalg.norm(vec)) - 1) < 1e-5
        vec[:] = 0  # a caller's copy: the table keeps its row
    assert len({verbs.verb_embedding(v).tobytes() for v in VERBS}) == len(VERBS)


def test_an_unknown_verb_is_refused_by_name() -> None:
    with pytest.raises(ValueError, match="unknown verb 'juggle'"):
        verbs.verb_embedding("juggle")


def test_a_policy_worker_loads_no_text_model_no_transformers_and_no_training_code() -> None:
    # a worker embeds the verbs from the table and loads a checkpoint without training's imports (about 120 MB less)
    code = ("import sys; import services.policy.worker; from funcanon.policy.compiled import frozen_policy;"
            "from funcanon.policy.config import DEFAULT_CKPT; from funcanon.policy.verbs import verb_embedding;"
            "frozen_policy(DEFAULT_CKPT); [verb_embedding(v) for v in ('grasp', 'pour')];"
            "print(sorted(m for m in sys.modules if m.split('.')[0] in ('sentence_transformers', 'transformers')"
            " or m in ('funcanon.policy.train', 'funcanon.policy.dataset', 'diffusers.training_utils')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True)
    assert out.stdout.strip() == "[]", out.stdout
