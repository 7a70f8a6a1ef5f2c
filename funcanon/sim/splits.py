"""The fixed train and test splits of the sim benchmark's variation levels, kept in one file (`splits.json`).

Per task and role: the `base` instance (pose level), and for the `instance` and `category` levels the
instances, category -> seeds, of each split. Test instances are never used for training data. The file is
written by `python -m funcanon.sim.splits` from the rules below (which instances the robot can handle at all)
and committed; a test checks that the rules still give the committed file.
"""

from __future__ import annotations

import json
from functools import cache
from pathlib import Path
from typing import Any

from funcanon.objects import make_object
from funcanon.objects.families import ProceduralObject
from funcanon.sim.experts import free_floor_point, grasp_width, handle_grasp

PATH = Path(__file__).with_name("splits.json")
LEVELS = ("pose", "instance", "category")
SPLITS = ("train", "test")
PER_SPLIT = 10
MAX_GRASP_WIDTH = 0.072  # m: the Panda opens to 8 cm
MAX_OBJECT_SIZE = (0.12, 0.14)  # m: footprint and height of what is put in a receptacle (no taller, no tipping)
MIN_FREE_FLOOR = 0.045  # m: room for the widest graspable object, with a margin

# task -> role -> (base instance, categories at category level: train, test). Roles are in the order of the
# task's action primitives: what is grasped first.
DESIGN: dict[str, dict[str, tuple[tuple[str, int], list[str], list[str]]]] = {
    "put_in": {"object": (("can", 26), ["cookie"], ["apple"]),
               "receptacle": (("bowl", 6), ["plant pot"], ["basket"])},
    "pour": {"actor": (("mug", 0), ["kettle"], ["teacup"]),
             "target": (("bowl", 6), ["bowl", "cup"], ["bowl"])},
    "water": {"actor": (("watering can", 0), ["kettle"], ["teapot"]),
              "target": (("plant pot", 0), ["plant pot"], ["plant pot"])},
}


def usable(role: str, obj: ProceduralObject) -> bool:
    """Whether the robot can play this role with the object at all (what any expert or policy needs)."""
    try:
        if role == "object":
            ext = obj.mesh.extents
            return grasp_width(obj) <= MAX_GRASP_WIDTH and max(ext[:2]) <= MAX_OBJECT_SIZE[0] \
                and ext[2] <= MAX_OBJECT_SIZE[1]
        if role == "receptacle":
            free_floor_point(obj, MIN_FREE_FLOOR)
        elif role == "actor":
            handle_grasp(obj)
    except ValueError:
        return False
    return True


def _seeds(task: str, role: str, category: str, skip: set[int], n: int) -> list[int]:
    seeds: list[int] = []
    seed = 0
    while len(seeds) < n:
        if seed not in skip and usable(role, make_object(category, seed)):
            seeds.append(seed)
        seed += 1
        if seed > 500:
            raise RuntimeError(f"fewer than {n} usable {category} instances for {task}/{role}")
    return seeds


def build() -> dict[str, Any]:
    """The splits from the design table and the usability rules."""
    tasks: dict[str, Any] = {}
    for task, roles in DESIGN.items():
        tasks[task] = {}
        for role, ((base_cat, base_seed), cat_train, cat_test) in roles.items():
            own = _seeds(task, role, base_cat, {base_seed}, 2 * PER_SPLIT)
            entry: dict[str, Any] = {"base": [base_cat, base_seed],
                                     "instance": {"train": {base_cat: own[:PER_SPLIT]},
                                                  "test": {base_cat: own[PER_SPLIT:]}}}
            category: dict[str, dict[str, list[int]]] = {"train": {}, "test": {}}
            for split, cats in (("train", cat_train), ("test", cat_test)):
                for cat in cats:
                    if cat == base_cat:  # the role keeps its category: its instances, split as above
                        category[split][cat] = entry["instance"][split][cat]
                    else:
                        pool = _seeds(task, role, cat, set(), 2 * PER_SPLIT)
                        category[split][cat] = pool[:PER_SPLIT] if split == "train" else pool[PER_SPLIT:]
            entry["category"] = category
            tasks[task][role] = entry
    return {"generated_by": "python -m funcanon.sim.splits", "tasks": tasks}


@cache
def load() -> dict[str, Any]:
    tasks: dict[str, Any] = json.loads(PATH.read_text())["tasks"]
    return tasks


def roles(task: str) -> list[str]:
    return list(load()[task])


def choices(task: str, role: str, level: str, split: str) -> list[tuple[str, int]]:
    """The (category, seed) instances a role can take at a level and split."""
    if task not in load():
        raise ValueError(f"unknown task '{task}': choose one of {', '.join(load())}")
    if level not in LEVELS:
        raise ValueError(f"unknown level '{level}': choose one of {', '.join(LEVELS)}")
    if split not in SPLITS:
        raise ValueError(f"unknown split '{split}': choose train or test")
    entry = load()[task][role]
    if level == "pose":
        return [(entry["base"][0], int(entry["base"][1]))]
    return [(cat, int(s)) for cat, seeds in entry[level][split].items() for s in seeds]


def main() -> None:
    PATH.write_text(json.dumps(build(), indent=1) + "\n")
    print(f"wrote {PATH}")


if __name__ == "__main__":
    main()
