"""The gateway's own logic, apart from the stack (tests/test_stack.py runs it over every service)."""

from __future__ import annotations

from services.gateway.runner import scene_categories


def step(action: str, actor: str, obj: str) -> dict[str, str]:
    return {"action": action, "actor": actor, "object": obj}


def test_the_sim_scene_holds_the_objects_the_instruction_names() -> None:
    pour = [step("grasp", "robot gripper", "kettle"), step("pour", "kettle", "cup")]
    assert scene_categories("pour", pour) == {"actor": "kettle", "target": "cup"}
    place = [step("grasp", "robot gripper", "can"), step("place", "can", "bowl")]
    assert scene_categories("put_in", place) == {"object": "can", "receptacle": "bowl"}
    unknown = [step("grasp", "robot gripper", "jug"), step("pour", "jug", "cup")]
    assert scene_categories("pour", unknown) == {"target": "cup"}  # no jug in the sim: the level draws the actor
