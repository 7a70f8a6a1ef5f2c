"""Task decomposition (the paper's component A): instruction -> plan of actor-verb-object steps."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Literal

from funcanon.chat import ChatUnavailable as LLMUnavailable
from funcanon.decompose.errors import DecomposeError
from funcanon.decompose.grounding import SceneGrounder
from funcanon.decompose.llm import LLMClient, LLMInvalidReply, LLMSettings
from funcanon.decompose.rules import decompose_rules
from funcanon.schemas import GRIPPER, Plan

MAX_INSTRUCTION_CHARS = 2000
Backend = Literal["rules", "llm"]
BACKENDS: tuple[str, ...] = ("rules", "llm")

__all__ = ["BACKENDS", "MAX_INSTRUCTION_CHARS", "DecomposeError", "decompose"]


def _check_instruction(instruction: str) -> None:
    if not isinstance(instruction, str) or not instruction.strip():
        raise DecomposeError("the instruction is empty")
    if len(instruction) > MAX_INSTRUCTION_CHARS:
        raise DecomposeError(f"the instruction has {len(instruction)} characters; the limit is {MAX_INSTRUCTION_CHARS}")


def _ground_plan(plan: Plan, ground: SceneGrounder) -> Plan:
    steps = [
        s.model_copy(update={"actor": s.actor if s.actor == GRIPPER else ground(s.actor), "object": ground(s.object)})
        for s in plan.steps
    ]
    return plan.model_copy(update={"steps": steps})


def decompose(
    instruction: str,
    scene_objects: Sequence[str] | None = None,
    backend: Backend | str = "rules",
    llm_settings: LLMSettings | None = None,
) -> Plan:
    """Decompose `instruction` into a plan; with `scene_objects`, every object is one of those names.

    Raises DecomposeError (a one-line reason) for input that cannot be decomposed. The `llm` backend falls
    back to `rules` with a `warnings` entry when the server is unset, unreachable, or its reply stays invalid.
    """
    _check_instruction(instruction)
    if backend not in BACKENDS:
        raise DecomposeError(f"unknown backend '{backend}': choose one of {', '.join(BACKENDS)}")
    ground = SceneGrounder(scene_objects) if scene_objects is not None else None
    if backend == "llm":
        try:
            client = LLMClient(llm_settings)
        except LLMUnavailable as e:
            reason = f"llm backend unavailable ({e}); used the rules backend"
        else:
            try:
                plan = client.decompose(instruction)
                return _ground_plan(plan, ground) if ground else plan
            except LLMUnavailable as e:
                reason = f"llm backend unavailable ({e}); used the rules backend"
            except LLMInvalidReply as e:
                reason = f"llm reply invalid after one repair ({e}); used the rules backend"
            finally:
                client.close()
        plan = decompose_rules(instruction, ground)
        return plan.model_copy(update={"warnings": [reason, *plan.warnings]})
    return decompose_rules(instruction, ground)
